"""The simulated world: obstacles, synthetic sensors, kinematics, the constraint monitor, the
rendered camera.
"""
