# A real Pioneer 3-DX follower with Simulation Study B's parameters (Sec. 5.2:
# three P3-DX in Gazebo), on the same sensors as the lab AmigoBots: an RPLIDAR and
# a Logitech C270 looking for the predecessor's green ball.
#
#   platoon-agent --config configs/pioneer3dx.yaml --check
#   platoon-probe motor --config configs/pioneer3dx.yaml      # bring-up, docs/hardware.md
#
# Study B's values throughout, except beta_con (see there). "ours" marks values
# the paper does not give.
robot:
  id: p3dx2
  fleet: lab
  role: follower
  predecessor: p3dx1
  follower: null              # last robot: q_in = 1; set the follower's id for a middle robot
geometry:
  radius: 0.225               # Study B (ARIA's p3dx-sh.p says 250 mm for the bounding circle)
  predecessor_radius: 0.225
  half_wheelbase: 0.1905      # as configs/study_b.yaml; only the eq. 2 check reads it
  max_wheel_speed: 1.2        # ours: well below p3dx-sh.p's MaxVelocity 2200 mm/s
controller:
  d_des: 1.0
  d_col: 0.5                  # Study B; > r + r_prev = 0.45 m
  d_con: 12.0
  # Study B uses 0.6929 rad: 2 x 0.6929 = 79.4 deg, the horizontal FOV of its
  # simulated camera. A C270 sees only +-0.42 rad at 720p (docs/camera.md), and
  # the ball is ranged only when wholly in the frame: |beta| <= 0.42 - asin(R_ball
  # / d) - margin, 0.32 rad for a 5 cm ball at d_col = 0.5 m. 0.30 rad keeps the
  # predecessor in view over all of [d_col, d_con]. Restore 0.6929 only with a
  # camera of >= 80 deg horizontal FOV (and its calibration).
  beta_con: 0.30
  lam: 0.5
  rho_inf_d: 0.1
  rho_inf_beta: 0.1
  k_d: 0.4
  k_beta: 0.5
  delta: 0.6
  eps: 0.75
  u_max: 0.51
  w_max: 1.2
  zeta_d: 0.5
  zeta_beta: 0.255            # 0.85 beta_con
loop:
  rate_hz: 30                 # ours: the camera's frame rate
safety:
  detection_timeout: 0.3      # ours: 9 frames at 30 fps
  scan_timeout: 0.6           # ~3 rotations of an RPLIDAR A1
  q_timeout: 0.5
  pose_timeout: 0.5
  motor_status_timeout: 1.0   # SIPs every 100 ms
drivers:
  motor:
    type: arcos
    port: /dev/p3dx           # udev symlink of the USB-serial adapter on the HOST port
    robot_params: p3dx-sh     # P3-DX with the SH (ARCOS) controller
    baud: 9600
    host_baud: 38400          # p3dx-sh.p SwitchToBaudRate
    command: vel_rvel
    resend_period: 0.5
    watchdog_s: 2.0
    max_wheel_speed: 1.0      # device clamp behind the guard: ~2 x u_max
    max_rot_speed: 2.0        # rad/s, ~1.7 x w_max
  lidar:
    type: rplidar
    port: /dev/rplidar
    baud: 115200
    model: a1
    mount_x: 0.0              # measure on your robot
    mount_y: 0.0
    mount_yaw: 0.0
    min_range: 0.15
    max_range: 12.0
  camera:
    type: ball
    source: /dev/video-c270    # udev symlink (docs/hardware.md)
    width: 1280
    height: 720
    fps: 30.0
    fourcc: MJPG
    calibration_file: configs/camera/c270_1280x720.yaml   # nominal placeholder: calibrate
    mount_x_m: 0.0
    mount_y_m: 0.0
    mount_yaw_rad: 0.0
    max_age_s: 0.3
    detector:
      hsv_ranges: [[35, 80, 40, 85, 255, 255]]   # green
      ball_radius_m: 0.05
      min_radius_px: 4.0
      max_candidates: 1
link:
  # Safe by default: loopback only. This peer mode has NO security: anyone who reaches
  # the link can forge q (defeating the halt cascade), release e-stops and drive a
  # tele-operated leader (docs/safety.md, "The non-secure mode"). Robots on a network
  # belong in a secure fleet (configs/secure/, docs/deploy.md). To run open on a lab
  # network you trust anyway, say so on the command line (the agent then prints a
  # warning at start), e.g. --set 'link.listen=["tcp/0.0.0.0:7447"]'
  #   --set 'link.connect=["tcp/<p3dx1's address>:7447"]'
  # Explicit endpoints, no multicast (a lab Wi-Fi drops it, and explicit is auditable).
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  connect: []
  multicast_scouting: false
  lease_ms: 1000
telemetry:
  enabled: true
  sink: file
  path: runs/hardware/p3dx2.rrd
  clock: wall
  rate_hz: 10.0
  scan_rate_hz: 2.0
