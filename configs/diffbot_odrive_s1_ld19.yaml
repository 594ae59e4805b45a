# One build of today's parts (not a robot the paper used, and not one run here):
# a differential-drive base with two ODrive S1 (firmware 0.6, one axis each, on one
# CAN bus), an LDRobot LD19 and a UVC webcam, a green ball on the predecessor.
#
#   platoon-agent --config configs/diffbot_odrive_s1_ld19.yaml --check
#   platoon-probe motor --config configs/diffbot_odrive_s1_ld19.yaml   # passive: never arms
#   platoon-probe lidar --config configs/diffbot_odrive_s1_ld19.yaml
#
# "UNKNOWN:" marks what the project cannot know about your build: measure it or read
# it from the device before the first run (docs/hardware.md). Controller values are
# the AmigoBot file's (the paper's lab table), except d_col for the larger body.
robot:
  id: diffbot2
  fleet: lab
  role: follower
  predecessor: diffbot1
  follower: null              # last robot of the chain: q_in = 1 (no follower to wait for)
geometry:
  radius: 0.20                # UNKNOWN: the base's bounding-circle radius, m
  predecessor_radius: 0.20    # UNKNOWN: the predecessor's (same build assumed)
  half_wheelbase: 0.20        # UNKNOWN: half the wheel track, m (= drivers.motor.half_wheelbase)
  max_wheel_speed: 1.0        # UNKNOWN: what your motors and ODrive limits allow, m/s
controller:
  d_des: 1.0
  # The lab table says d_col = 0.2 m, below r + r_prev = 0.36 m: taken literally
  # the two discs would already touch at 0.2 m, and the loader rejects it
  # (d_col > r + r_prev, Sec. 3). 0.40 m is the nearest round value with some
  # clearance: 4 cm between the hulls, several times the camera's ranging error
  # there (<= 3 % of 0.4 m). (The paper's 0.2 m reads like a hull-to-hull gap.)
  d_col: 0.50                 # > radius + predecessor_radius = 0.40 (Sec. 3), 10 cm between hulls
  d_con: 12.0                 # lab table; the A1's range; a 5 cm ball still has a 6 px radius at 12 m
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
  rate_hz: 30                 # ours: the camera's frame rate (heartbeats 10 Hz, LD19 scans 10 Hz)
safety:
  # Stale means zero (docs/safety.md). Ours, from the sensors' rates:
  detection_timeout: 0.3      # 9 frames of the C270 at 30 fps
  scan_timeout: 0.3           # 3 rotations of the LD19 at 10 Hz
  q_timeout: 0.5              # unused by the last robot (q_in = 1), used when it gets a follower
  pose_timeout: 0.5
  motor_status_timeout: 0.5   # ODrive heartbeats every 100 ms (0.6 default)
drivers:
  motor:
    type: odrive
    interface: socketcan      # a USB-CAN adapter (candleLight/gs_usb) or a CAN HAT: ip link set can0 up type can bitrate 250000
    channel: can0
    bitrate: 250000           # UNKNOWN: the S1s' CAN baud (ODrive GUI / odrivetool: can.config.baud_rate)
    firmware: "0.6"           # ODrive S1 ships 0.6.x; "auto" asks Get_Version at start
    left_node: 0              # UNKNOWN: each S1's axis0.config.can.node_id
    right_node: 1
    wheel_radius: 0.0825      # UNKNOWN: measure (6.5" hub motor assumed), m
    half_wheelbase: 0.20      # UNKNOWN: measure, m (= geometry.half_wheelbase)
    left_sign: 1              # UNKNOWN: check on the bench which sign rolls each wheel forward
    right_sign: -1
    max_wheel_turns_per_s: 2.0  # device clamp behind the guard: ~1 m/s at r = 0.0825 m
    heartbeat_timeout: 0.5    # 5 heartbeats of 100 ms
    command_period: 0.05      # feeds the S1 watchdog: enable it (axis0.config.enable_watchdog, e.g. 0.5 s)
    command_timeout: 0.5
    input_mode: passthrough
  lidar:
    type: ldlidar
    port: /dev/ldlidar        # UNKNOWN: udev symlink of the LD19's USB-UART adapter
    model: ld19               # 230400 baud, 4.5 kHz, 10 Hz; streams without commands
    mount_x: 0.0              # UNKNOWN: measure, lidar centre in the body frame, m
    mount_y: 0.0
    mount_yaw: 0.0            # UNKNOWN: rad, where the lidar's 0 deg points
    clockwise: true           # the manual's convention; check with a box straight ahead
    min_range: 0.05
    max_range: 12.0           # LD19 datasheet: 12 m
  camera:
    type: ball
    # UNKNOWN: your webcam's capture node (a udev symlink must start with /dev/video).
    source: /dev/video0
    width: 1280               # the paper's 720p ...
    height: 720
    fps: 30.0                 # UNKNOWN: check the granted mode with platoon-probe camera
    fourcc: MJPG
    # UNKNOWN: a placeholder (the C270's nominal intrinsics). Calibrate YOUR webcam at
    # 1280x720 (platoon-calibrate, docs/camera.md), point here, re-check beta_con.
    calibration_file: configs/camera/c270_1280x720.yaml
    mount_x_m: 0.0            # measure: camera position and yaw in the body frame
    mount_y_m: 0.0
    mount_yaw_rad: 0.0
    max_age_s: 0.3
    detector:
      hsv_ranges: [[35, 80, 40, 85, 255, 255]]   # green; sample yours (docs/camera.md, 3.)
      ball_radius_m: 0.05     # measure the predecessor's ball: every range scales with it
      min_radius_px: 4.0
      max_candidates: 1
link:
  # Explicit endpoints, no multicast (a lab Wi-Fi drops it, and explicit is auditable).
  # This robot listens on its own address; it connects to its predecessor's.
  mode: peer
  listen: ["tcp/0.0.0.0:7447"]
  connect: ["tcp/192.168.1.11:7447"]   # UNKNOWN: your predecessor's address
  multicast_scouting: false
  lease_ms: 1000              # a silent neighbour reads as dead after ~1 s
telemetry:
  enabled: true
  sink: file
  path: runs/hardware/diffbot2.rrd   # relative to the agent's working directory
  clock: wall                 # driver clock time.monotonic(), stamped as wall time
  rate_hz: 10.0
  scan_rate_hz: 2.0
