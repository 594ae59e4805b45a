name: slalom
description: A slalom through alternating discs (about 1.8 m clear to the far wall), 5 robots.
robot_config: ../study_a.yaml
duration: 180
dt: 0.01
seed: 3
world:
  bounds: [-6, -3, 26, 3]
  discs:
    - {center: [4.0, 0.9], radius: 0.3}
    - {center: [8.0, -0.9], radius: 0.3}
    - {center: [12.0, 0.9], radius: 0.3}
    - {center: [16.0, -0.9], radius: 0.3}
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
  - {id: f3, pose: [-3, 0, 0]}
  - {id: f4, pose: [-4, 0, 0]}
leader:
  waypoints: [[4.0, -1.0], [8.0, 1.0], [12.0, -1.0], [16.0, 1.0], [21.0, 0.0]]
