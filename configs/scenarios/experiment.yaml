name: experiment
description: >
  Like the paper's real-world experiment (Sec. 5.3, Figs. 10-12): 2 AmigoBots in
  a lab room with a desk, a chair, a bin and a cabinet; the leader tele-operated,
  replayed from a recorded joystick trace with stop-and-go; the follower ranges
  the green ball with a rendered Logitech C270 (1280x720, 30 fps) and the real
  ball detector.
robot_config: ../amigobot.yaml
duration: 120
dt: 0.01
seed: 3
monitor:
  settle_seconds: 8
world:
  bounds: [-1.5, -1.5, 9.5, 3.5]     # the room's walls
  polygons:
    - {points: [[2.0, -1.5], [3.2, -1.5], [3.2, -0.55], [2.0, -0.55]]}   # desk, south wall
    - {points: [[5.6, 2.15], [6.8, 2.15], [6.8, 3.5], [5.6, 3.5]]}       # cabinet, north wall
  discs:
    - {center: [4.0, 1.6], radius: 0.22}     # chair inside the left curve
    - {center: [6.0, 0.55], radius: 0.2}     # bin beside the straight
robots:
  - {id: amigo1, pose: [1, 0, 0]}
  - {id: amigo2, pose: [0, 0, 0]}
leader:
  trace: experiment_joystick.csv     # t, u, w at 10 Hz (the file says how it was made)
rendered_camera:
  enabled: true
  calibration: ../camera/c270_1280x720.yaml
  rate_hz: 30
  noise_std: 2.0
