name: study_a
description: >
  A course like the paper's Study A (Fig. 4): 5 robots, an obstacle on one
  side, a narrow passage between obstacles on both sides, two sharp corners.
robot_config: ../study_a.yaml
duration: 180
dt: 0.01
seed: 1
world:
  bounds: [-6, -3.5, 22, 14]
  discs:
    - {center: [3.0, 0.85], radius: 0.35}     # one side (left of the path)
    - {center: [8.0, 0.95], radius: 0.3}      # narrow passage: both sides,
    - {center: [8.0, -0.95], radius: 0.3}      #   1.3 m clear
    - {center: [13.3, 4.0], radius: 0.35}     # one side after the first corner
  walls:
    - {start: [-6, 2.0], end: [10.5, 2.0], thickness: 0.2}     # north wall of the first leg
    - {start: [10.5, 2.0], end: [10.5, 14.0], thickness: 0.2}  # inner corner of the first turn
    - {start: [14.5, -3.5], end: [14.5, 9.0], thickness: 0.2}  # outer wall of the first turn
    - {start: [14.5, 9.0], end: [22.0, 9.0], thickness: 0.2}   # inner corner of the second turn
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
  - {id: f3, pose: [-3, 0, 0]}
  - {id: f4, pose: [-4, 0, 0]}
leader:
  waypoints: [[11.5, 0.0], [12.5, 2.5], [12.5, 10.5], [14.5, 11.5], [20.0, 11.5]]
