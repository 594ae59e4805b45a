name: narrow_gap
description: >
  A 0.8 m gap between two discs, narrower than 2 (r + delta) = 1.4 m, where
  the obstacle terms never switch off. The printed and "excess" q readings
  deadlock here (control-law.md, docs/results.md); the default "guarded"
  reading passes. Run it with --set controller.q_reading=printed to see the
  stall detected and reported.
robot_config: ../study_a.yaml
duration: 150
dt: 0.01
seed: 6
monitor:
  stall_seconds: 30
world:
  bounds: [-6, -4, 20, 4]
  discs:
    - {center: [7.0, 0.9], radius: 0.5}
    - {center: [7.0, -0.9], radius: 0.5}
robots:
  - {id: leader, pose: [0, 0, 0]}
  - {id: f1, pose: [-1, 0, 0]}
  - {id: f2, pose: [-2, 0, 0]}
  - {id: f3, pose: [-3, 0, 0]}
  - {id: f4, pose: [-4, 0, 0]}
leader:
  waypoints: [[15, 0]]
