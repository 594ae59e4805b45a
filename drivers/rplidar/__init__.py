"""Slamtec RPLIDAR: protocol, rotation assembly, driver, probe."""
