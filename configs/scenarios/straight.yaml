name: straight
description: Obstacle-free straight run of 20 m, 5 robots (checks the q steady state).
robot_config: ../study_a.yaml
duration: 120
dt: 0.01
seed: 1
world:
  bounds: [-6, -4, 26, 4]
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
  - {id: f3, pose: [-3, 0, 0]}
  - {id: f4, pose: [-4, 0, 0]}
leader:
  waypoints: [[20, 0]]
