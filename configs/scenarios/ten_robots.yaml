name: ten_robots
description: A platoon of 10 robots on a wide curve (the q cascade over a long chain).
robot_config: ../study_a.yaml
duration: 240
dt: 0.01
seed: 5
world:
  bounds: [-11, -4, 30, 30]
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
  - {id: f3, pose: [-3, 0, 0]}
  - {id: f4, pose: [-4, 0, 0]}
  - {id: f5, pose: [-5, 0, 0]}
  - {id: f6, pose: [-6, 0, 0]}
  - {id: f7, pose: [-7, 0, 0]}
  - {id: f8, pose: [-8, 0, 0]}
  - {id: f9, pose: [-9, 0, 0]}
leader:
  waypoints: [[6, 0], [12, 2], [17, 6], [20, 12], [21, 20]]
