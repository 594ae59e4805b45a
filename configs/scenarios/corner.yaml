name: corner
description: A corridor 1.5 m wide with one 90-degree left corner, 5 robots (the leader's own clearance at an inner corner).
robot_config: ../study_a.yaml
duration: 150
dt: 0.01
seed: 13
world:
  bounds: [-7, -3, 14, 14]
  walls:
    - {start: [-7, -0.75], end: [10.75, -0.75], thickness: 0.1}
    - {start: [10.75, -0.75], end: [10.75, 14], thickness: 0.1}
    - {start: [-7, 0.75], end: [9.25, 0.75], thickness: 0.1}
    - {start: [9.25, 0.75], end: [9.25, 14], thickness: 0.1}
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
  - {id: f3, pose: [-3, 0, 0]}
  - {id: f4, pose: [-4, 0, 0]}
leader:
  waypoints: [[10.0, 0.0], [10.0, 10.0]]
