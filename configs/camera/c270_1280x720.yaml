%YAML 1.2
---
# NOMINAL PLACEHOLDER, NOT A CALIBRATION: replace with the output of
#   platoon-calibrate --rows 6 --cols 9 --square-m 0.025 --camera /dev/video0 --width 1280 --height 720 --out <this file>
# (docs/camera.md). Values for a Logitech C270 from public data: 4.0 mm lens, 2.8 um pixels,
# 1280x960 sensor -> f ~ 1430 px at full sensor (Horus 3D-scanner docs: 1430 px at 1280x960);
# Logitech's 55 deg diagonal FOV matches 1280x720 as a centre crop of the sensor (f ~ 1410 px).
# 1280x720 crops the sensor, so f is the full-sensor value (~1420 px, HFOV ~48 deg).
# Distortion: small placeholder values; the real ones come from calibration.
image_width: 1280
image_height: 720
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1420., 0., 639.5, 0., 1420., 359.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.02, -0.050000000000000003, 0., 0., 0. ]
nominal_placeholder: 1
calibration_time: none (nominal)
