# A real AmigoBot follower: the paper's lab experiment (Sec. 5.3, two AmigoBots,
# LiDAR, Odroid, Logitech C270 at 720p/30 fps, a green ball on the predecessor).
#
#   platoon-agent --config configs/amigobot.yaml --check
#   platoon-probe motor  --config configs/amigobot.yaml     # bring-up, docs/hardware.md
#   platoon-agent --config configs/amigobot.yaml
#
# Controller values are the paper's lab table, except the two the hardware cannot
# honour (d_col, beta_con: see the comments there). Anything not in the paper is
# marked "ours". Per-robot values (ids, endpoints, ports) are usually given with
# --set, e.g. --set robot.id=amigo3 --set robot.predecessor=amigo2.
robot:
  id: amigo2
  fleet: lab
  role: follower
  predecessor: amigo1         # the leader of the paper's two-robot run
  follower: null              # last robot of the chain: q_in = 1 (no follower to wait for)
geometry:
  radius: 0.18                # AmigoBot: 180 mm (protocols.md, ARCOS)
  predecessor_radius: 0.18    # the predecessor is an AmigoBot too
  # 1 / DiffConvFactor (amigo.p: 0.011 /mm), the value the driver's odometry uses. The body
  # is 279 mm wide, so measure the real wheel track; only the eq. 2 check reads this.
  half_wheelbase: 0.0909
  max_wheel_speed: 1.0        # AmigoBot MaxVelocity 1000 mm/s (amigo.p)
controller:
  d_des: 1.0
  # The lab table says d_col = 0.2 m, below r + r_prev = 0.36 m: taken literally
  # the two discs would already touch at 0.2 m, and the loader rejects it
  # (d_col > r + r_prev, Sec. 3). 0.40 m is the nearest round value with some
  # clearance: 4 cm between the hulls, several times the camera's ranging error
  # there (<= 3 % of 0.4 m). (The paper's 0.2 m reads like a hull-to-hull gap.)
  d_col: 0.40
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
  rate_hz: 30                 # ours: the camera's frame rate (SIPs come at 10 Hz, scans at 5.5 Hz)
safety:
  # Stale means zero (docs/safety.md). Ours, from the sensors' rates:
  detection_timeout: 0.3      # 9 frames of the C270 at 30 fps
  scan_timeout: 0.6           # ~3 rotations of an RPLIDAR A1 at 5.5 Hz
  q_timeout: 0.5              # unused by the last robot (q_in = 1), used when it gets a follower
  pose_timeout: 0.5
  motor_status_timeout: 1.0   # SIPs every 100 ms
drivers:
  motor:
    type: arcos
    port: /dev/amigobot       # udev symlink of the USB-serial adapter (docs/hardware.md)
    robot_params: amigo       # AmigoBot (H8) conversion factors; "amigo-sh" for an AmigoBot-SH
    baud: 9600                # the robot syncs at 9600 ...
    host_baud: 38400          # ... then HOSTBAUD to 38400 (amigo.p SwitchToBaudRate)
    command: vel_rvel
    resend_period: 0.5        # ARIA's; the robot's watchdog is 2 s
    watchdog_s: 2.0
    # Device clamp behind the guard (defence in depth): 2 x u_max, 3 x w_max.
    max_wheel_speed: 0.5
    max_rot_speed: 1.0
  lidar:
    type: rplidar
    port: /dev/rplidar        # udev symlink (Slamtec's CP2102 adapter)
    baud: 115200
    model: a1                 # the paper says only "a LiDAR sensor"; an A1 is assumed
    mount_x: 0.0              # measure on your robot: lidar centre in the body frame, m
    mount_y: 0.0
    mount_yaw: 0.0            # rad, where the lidar's 0 deg (cable side opposite) points
    min_range: 0.15
    max_range: 12.0
  camera:
    type: ball
    # udev symlink of the webcam's capture node; it must start with /dev/video (the
    # driver treats other paths as video files), or use /dev/video0 directly.
    source: /dev/video-c270
    width: 1280               # the paper's 720p ...
    height: 720
    fps: 30.0                 # ... at 30 fps: MJPG is the only C270 mode that does it
    fourcc: MJPG
    # Nominal placeholder (docs/camera.md): calibrate each camera and point here.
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
  # Safe by default: loopback only. This peer mode has NO security: anyone who reaches
  # the link can forge q (defeating the halt cascade), release e-stops and drive a
  # tele-operated leader (docs/safety.md, "The non-secure mode"). Robots on a network
  # belong in a secure fleet (configs/secure/, docs/deploy.md). To run open on a lab
  # network you trust anyway, say so on the command line (the agent then prints a
  # warning at start), e.g. --set 'link.listen=["tcp/0.0.0.0:7447"]'
  #   --set 'link.connect=["tcp/<amigo1's address>:7447"]'
  # Explicit endpoints, no multicast (a lab Wi-Fi drops it, and explicit is auditable).
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  connect: []
  multicast_scouting: false
  lease_ms: 1000              # a silent neighbour reads as dead after ~1 s
telemetry:
  enabled: true
  sink: file
  path: runs/hardware/amigo2.rrd   # relative to the agent's working directory
  clock: wall                 # driver clock time.monotonic(), stamped as wall time
  rate_hz: 10.0
  scan_rate_hz: 2.0
