name: short
description: A short obstacle-free run of 3 robots (fast multi-process checks in CI).
robot_config: ../study_a.yaml
duration: 60
dt: 0.01
seed: 7
monitor:
  settle_seconds: 3
world:
  bounds: [-4, -3, 10, 3]
  discs:
    - {center: [3.0, 0.9], radius: 0.3}    # one side, inside r + delta of the path
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
leader:
  waypoints: [[6, 0]]
