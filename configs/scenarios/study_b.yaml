name: study_b
description: >
  Like the paper's Simulation Study B (Sec. 5.2, Fig. 7): 3 Pioneer 3-DX in a
  confined two-room workspace with furniture (cabinets, tables, a sofa, a bin, a
  pillar in the passage), the leader at 0.5 m/s, each follower ranging a green
  ball on its predecessor with a rendered 100-degree camera and the real ball
  detector.
robot_config: ../study_b.yaml
duration: 150
dt: 0.01
seed: 2
monitor:
  settle_seconds: 8
world:
  bounds: [-2, -2, 14, 10]           # the outer walls of the workspace
  walls:
    - {start: [-2, 2.5], end: [8.6, 2.5], thickness: 0.2}     # between the two rooms
    - {start: [8.5, 2.4], end: [8.5, 4.0], thickness: 0.2}    # a short return of it
  polygons:
    - {points: [[3.0, -2.0], [4.6, -2.0], [4.6, -0.9], [3.0, -0.9]]}   # cabinet, south wall
    - {points: [[6.0, 0.65], [7.4, 0.65], [7.4, 1.35], [6.0, 1.35]]}       # table, north side
    - {points: [[12.1, 1.0], [14.0, 1.0], [14.0, 3.0], [12.1, 3.0]]}   # shelf, east wall
    - {points: [[3.0, 4.3], [5.0, 4.3], [5.0, 5.6], [3.0, 5.6]]}       # sofa, upper room
    - {points: [[6.2, 7.15], [7.6, 7.15], [7.6, 8.4], [6.2, 8.4]]}       # table, upper room
  discs:
    - {center: [10.4, 2.6], radius: 0.25}    # pillar in the passage between the rooms
    - {center: [4.0, 7.05], radius: 0.25}     # bin beside the upper path
robots:
  - {id: leader, pose: [1, 0, 0]}
  - {id: f1, pose: [0, 0, 0]}
  - {id: f2, pose: [-1, 0, 0]}
leader:
  waypoints: [[11.2, 0.0], [11.2, 6.5], [0.5, 6.5]]
  cruise_speed: 0.5                 # "the commanded speed of the leader robot"
rendered_camera:
  enabled: true
  calibration: ../camera/wide100_640x480.yaml
  rate_hz: 30
  noise_std: 2.0
