"""LDRobot LD06 / LD19 / STL-27L: packet protocol, driver, probe."""
