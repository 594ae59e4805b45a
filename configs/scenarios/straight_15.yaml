name: straight_15
description: Obstacle-free straight run of 20 m, 15 robots (start-up time must not grow with the platoon, docs/results.md).
robot_config: ../study_a.yaml
duration: 120
dt: 0.01
seed: 11
world:
  bounds: [-17, -4, 26, 4]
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
  - {id: f10, pose: [-10, 0, 0]}
  - {id: f11, pose: [-11, 0, 0]}
  - {id: f12, pose: [-12, 0, 0]}
  - {id: f13, pose: [-13, 0, 0]}
  - {id: f14, pose: [-14, 0, 0]}
leader:
  waypoints: [[20, 0]]
