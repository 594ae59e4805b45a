"""USB webcam ball camera: detector, driver, renderer, calibration, probe."""
