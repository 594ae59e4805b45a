name: narrow_gap
description: >
  Known limitation: a 0.8 m gap between two discs, narrower than 2 (r + delta)
  = 1.4 m, where the obstacle terms never switch off. The printed law
  deadlocks here (control-law.md); kept to show what the runtime does.
robot_config: ../study_a.yaml
duration: 150
dt: 0.01
seed: 6
expect: stall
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
