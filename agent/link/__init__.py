"""The robot's Zenoh link: q, e-stop, teleop, the wire formats, security and the fleet router."""
