name: corridor
description: A corridor 2.4 m wide with two 90-degree turns, 5 robots.
robot_config: ../study_a.yaml
duration: 180
dt: 0.01
seed: 2
world:
  bounds: [-7, -3, 23, 12]
  walls:
    - {start: [-7, -1.2], end: [11.2, -1.2], thickness: 0.1}
    - {start: [11.2, -1.2], end: [11.2, 6.8], thickness: 0.1}
    - {start: [11.2, 6.8], end: [23, 6.8], thickness: 0.1}
    - {start: [-7, 1.2], end: [8.8, 1.2], thickness: 0.1}
    - {start: [8.8, 1.2], end: [8.8, 9.2], thickness: 0.1}
    - {start: [8.8, 9.2], end: [23, 9.2], thickness: 0.1}
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
  - {id: f3, pose: [-3, 0, 0]}
  - {id: f4, pose: [-4, 0, 0]}
leader:
  waypoints: [[10.0, 0.0], [10.0, 8.0], [20.0, 8.0]]
