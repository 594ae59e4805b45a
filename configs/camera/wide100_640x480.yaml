%YAML 1.2
---
# A SIMULATED wide-angle camera for Study B (configs/scenarios/study_b.yaml), not a
# real device: ideal pinhole, 640x480, 100 deg horizontal FOV (fx = 320 / tan(50 deg)
# = 268.5 px), no distortion. Study B's beta_con = 0.6929 rad is the half FOV of the
# paper's Gazebo camera (~80 deg), but the ball detector ranges the ball only when it
# is wholly in the frame: |beta| <= half FOV - asin(R_ball / d) - a few px. With 100
# deg that is 0.75 rad for a 5 cm ball at d_col = 0.5 m, above 0.6929, so the
# paper's hard bound |beta| < beta_con really means "in view" (docs/results.md).
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 268.5, 0., 319.5, 0., 268.5, 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
nominal_placeholder: 1
calibration_time: none (simulated)
