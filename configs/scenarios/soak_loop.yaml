name: soak_loop
description: >
  A closed course for soak runs: 3 robots lap a 10 m x 6 m room with two
  obstacles beside the path, as many laps as the duration allows
  (benchmarks/soak.py sets the duration and adds random faults).
robot_config: ../study_a.yaml
duration: 200
dt: 0.01
seed: 11
monitor:
  settle_seconds: 3
world:
  bounds: [-4, -3, 11, 8]
  discs:
    - {center: [4.0, 0.95], radius: 0.3}    # beside the first leg
    - {center: [7.9, 2.5], radius: 0.3}     # outside the second leg
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
leader:
  waypoints: [[7.0, 0.0], [7.0, 5.0], [0.0, 5.0], [0.0, 0.0]]
  laps: 2
