"""The agent process: drivers wired to the controller and the link, its CLI and the device probe."""
