"""Bottom layer of the robot side: the config schema, ids and key expressions, the robot config.
Imports nothing of ours but drivers' base types.
"""
