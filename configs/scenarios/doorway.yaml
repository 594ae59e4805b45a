name: doorway
description: A wall across the room with a 2.0 m doorway, 5 robots.
robot_config: ../study_a.yaml
duration: 120
dt: 0.01
seed: 4
world:
  bounds: [-6, -5, 20, 5]
  walls:
    - {start: [8, -5], end: [8, -1.0], thickness: 0.2}
    - {start: [8, 1.0], end: [8, 5], thickness: 0.2}
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
  - {id: f3, pose: [-3, 0, 0]}
  - {id: f4, pose: [-4, 0, 0]}
leader:
  waypoints: [[15, 0]]
