"""Simulator: world geometry, synthetic sensors, unicycle kinematics and the bridge."""
