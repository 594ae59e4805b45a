name: straight_30
description: Obstacle-free straight run of 20 m, 30 robots (start-up time must not grow with the platoon, docs/results.md).
robot_config: ../study_a.yaml
duration: 150
dt: 0.01
seed: 12
world:
  bounds: [-32, -4, 26, 4]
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
  - {id: f15, pose: [-15, 0, 0]}
  - {id: f16, pose: [-16, 0, 0]}
  - {id: f17, pose: [-17, 0, 0]}
  - {id: f18, pose: [-18, 0, 0]}
  - {id: f19, pose: [-19, 0, 0]}
  - {id: f20, pose: [-20, 0, 0]}
  - {id: f21, pose: [-21, 0, 0]}
  - {id: f22, pose: [-22, 0, 0]}
  - {id: f23, pose: [-23, 0, 0]}
  - {id: f24, pose: [-24, 0, 0]}
  - {id: f25, pose: [-25, 0, 0]}
  - {id: f26, pose: [-26, 0, 0]}
  - {id: f27, pose: [-27, 0, 0]}
  - {id: f28, pose: [-28, 0, 0]}
  - {id: f29, pose: [-29, 0, 0]}
leader:
  waypoints: [[20, 0]]
