# A TurtleBot 4 (iRobot Create 3 base, RPLIDAR A1M8) as a platoon follower, its base and
# LiDAR reached as ROS 2 nodes over Zenoh (rmw_zenoh; docs/ros2.md). No ROS installation is
# needed on the computer that runs platoon-agent; it must reach the robot's Zenoh router.
#
#   platoon-agent --config configs/turtlebot4.yaml --check
#   platoon-agent --config configs/turtlebot4.yaml --set robot.id=tb2 --set robot.predecessor=tb1
#
# Geometry and limits from the public TurtleBot 4 / Create 3 specifications:
# Create 3 max speed 0.306 m/s, wheel separation 233 mm; TurtleBot 4 diameter 341.6 mm.
# UNKNOWN to this project (check on your robot, marked below): the robot's ROS 2
# namespace, whether its firmware runs rmw_zenoh (Create 3 firmware for Jazzy) or needs
# zenoh-bridge-ros2dds next to it, the LiDAR's mount pose, the real odometry rate.
#
# The camera: the OAK-D's ROS 2 image topic through ros2_image into the same ball
# detector as a USB camera (calibrate it at the streamed size, docs/camera.md).
robot:
  id: tb2
  fleet: lab
  role: follower
  predecessor: tb1
  follower: null
geometry:
  radius: 0.171               # TurtleBot 4: 341.6 mm diameter
  predecessor_radius: 0.171
  half_wheelbase: 0.1165      # Create 3: 233 mm wheel separation
  max_wheel_speed: 0.306      # Create 3: 0.306 m/s
controller:
  d_des: 1.0
  # The lab table says d_col = 0.2 m, below r + r_prev = 0.36 m: taken literally
  # the two discs would already touch at 0.2 m, and the loader rejects it
  # (d_col > r + r_prev, Sec. 3). 0.40 m is the nearest round value with some
  # clearance: 4 cm between the hulls, several times the camera's ranging error
  # there (<= 3 % of 0.4 m). (The paper's 0.2 m reads like a hull-to-hull gap.)
  d_col: 0.40
  d_con: 12.0                 # the A1's range
  # The lab table says 0.48 rad, but the C270's horizontal half FOV is only
  # atan(640 / 1420) = 0.42 rad at 720p (docs/camera.md), and a ball is ranged only
  # when wholly in the frame: |beta| <= 0.42 - asin(R_ball / d) - margin. For a
  # 5 cm ball that is 0.295 rad at d_col = 0.4 m (measured on rendered views),
  # 0.37 rad at d_des = 1 m, 0.41 rad at 8 m. 0.28 rad keeps the predecessor
  # visible over the whole allowed range [d_col, d_con], so the hard bound the
  # controller guarantees (|beta| < beta_con) really means "in view". Re-check it
  # with your calibration and ball (platoon-probe camera prints the limit).
  beta_con: 0.28
  lam: 0.3
  rho_inf_d: 0.1
  rho_inf_beta: 0.085
  k_d: 0.095
  k_beta: 0.107
  delta: 0.5
  eps: 0.75
  u_max: 0.25
  w_max: 0.33                 # printed "w_sat = 0.33 m/s": a rate, rad/s
  zeta_d: 0.5
  zeta_beta: 0.238            # 0.85 beta_con
loop:
  rate_hz: 20                 # ours: the Create 3's odometry rate (20 Hz, unverified here)
safety:
  detection_timeout: 0.3      # 9 frames at 30 fps
  scan_timeout: 0.6           # ~4 sweeps of the A1 at ~7.5 Hz (TurtleBot 4 default, unverified)
  q_timeout: 0.5
  pose_timeout: 0.5
  motor_status_timeout: 0.5   # odometry older than this is a lost base
drivers:
  motor:
    type: ros2_twist
    connect: ["tcp/127.0.0.1:7447"]   # the robot's Zenoh router (rmw_zenohd's default port)
    convention: rmw_zenoh             # UNKNOWN: "bridge" if the base speaks DDS behind zenoh-bridge-ros2dds
    domain: 0                         # ROS_DOMAIN_ID of the robot
    namespace: ""                     # UNKNOWN: e.g. /robot1 when the TurtleBot 4 is namespaced
    cmd_vel_topic: cmd_vel
    odom_topic: odom
    timeout_s: 0.5
  lidar:
    type: ros2_scan
    connect: ["tcp/127.0.0.1:7447"]
    convention: rmw_zenoh
    domain: 0
    namespace: ""
    scan_topic: scan
    mount_x: 0.0              # UNKNOWN: measure (the A1 sits behind the centre on a TurtleBot 4)
    mount_y: 0.0
    mount_yaw: 0.0            # the TurtleBot 4's scan frame is turned; check with platoon-probe lidar
    min_range: 0.15           # RPLIDAR A1: 0.15-12 m
    max_range: 12.0
  camera:
    type: ros2_image          # the OAK-D's colour stream into the ball detector
    ros:
      connect: ["tcp/127.0.0.1:7447"]
      convention: rmw_zenoh
      domain: 0
      namespace: ""
    # UNKNOWN: the topic and size depend on the robot's oakd launch parameters; frames
    # must have the calibration's size (others count as size_mismatches, no detection)
    image_topic: oakd/rgb/image_raw
    compressed: false         # true for .../image_raw/compressed (jpeg/png)
    width: 1280
    height: 720
    # UNKNOWN: a nominal webcam calibration of the same size; calibrate the OAK-D
    # (platoon-calibrate, docs/camera.md) and point here
    calibration_file: configs/camera/c270_1280x720.yaml
    mount_x_m: 0.0            # UNKNOWN: measure the OAK-D's position and yaw in the body frame
    mount_y_m: 0.0
    mount_yaw_rad: 0.0
    max_age_s: 0.3
    detector:
      hsv_ranges: [[35, 80, 40, 85, 255, 255]]
      ball_radius_m: 0.05
      min_radius_px: 4.0
      max_candidates: 1
link:
  # loopback only, as every shipped config (docs/safety.md); 7448 because the robot's
  # rmw_zenohd holds 7447 on the same machine
  mode: peer
  listen: ["tcp/127.0.0.1:7448"]
  connect: []
  multicast_scouting: false
  lease_ms: 1000
telemetry:
  enabled: false
