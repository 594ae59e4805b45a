name: rendered_camera
description: >
  The short course with the rendered camera: each follower sees an image of
  the green ball on its predecessor (C270 intrinsics, 640x480, 30 fps, noise)
  and the real ball detector ranges it, as on the lab robots.
robot_config: ../study_a.yaml
duration: 60
dt: 0.01
seed: 8
monitor:
  settle_seconds: 3
world:
  bounds: [-4, -3, 10, 3]
  discs:
    - {center: [3.0, 0.9], radius: 0.3}
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
leader:
  waypoints: [[6, 0]]
rendered_camera:
  enabled: true
  calibration: ../camera/c270_640x480.yaml
  rate_hz: 30
  noise_std: 2.0
