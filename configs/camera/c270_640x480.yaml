%YAML 1.2
---
# NOMINAL PLACEHOLDER, NOT A CALIBRATION: replace with the output of
#   platoon-calibrate --rows 6 --cols 9 --square-m 0.025 --camera /dev/video0 --width 640 --height 480 --out <this file>
# (docs/camera.md). Values for a Logitech C270 from public data: 4.0 mm lens, 2.8 um pixels,
# 1280x960 sensor -> f ~ 1430 px at full sensor (Horus 3D-scanner docs: 1430 px at 1280x960);
# Logitech's 55 deg diagonal FOV matches 1280x720 as a centre crop of the sensor (f ~ 1410 px).
# 640x480 bins the full 1280x960 sensor 2x, so f is half (~710 px, HFOV ~48 deg).
# Distortion: small placeholder values; the real ones come from calibration.
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 710., 0., 319.5, 0., 710., 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.02, -0.050000000000000003, 0., 0., 0. ]
nominal_placeholder: 1
calibration_time: none (nominal)
