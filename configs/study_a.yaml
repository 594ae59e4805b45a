# Simulation Study A of the paper (Sec. 5.1): 5 disc robots, MATLAB course.
# Parameter values are the paper's; where it is silent the choice is ours and
# marked. Used as the robot parameter set of the scenarios under scenarios/.
robot:
  id: r0            # replaced per robot by the scenario
  fleet: sim
  role: follower
  predecessor: leader
geometry:
  radius: 0.2                 # r_i = 0.2 m
  predecessor_radius: 0.2
  half_wheelbase: 0.15        # ours: the paper gives only u_max, w_max
  max_wheel_speed: 0.5        # a = u_max
controller:
  d_des: 1.0
  d_col: 0.5
  d_con: 4.0
  beta_con: 0.48
  lam: 1.0
  rho_inf_d: 0.1
  rho_inf_beta: 0.1
  k_d: 1.0
  k_beta: 1.0
  delta: 0.5
  eps: 0.75
  u_max: 0.5
  w_max: 0.56
  zeta_d: 0.5
  zeta_beta: 0.408            # 0.85 beta_con
leader:
  cruise_speed: 0.4           # ours: the paper does not state the leader's speed
  k_p: 1.0
  k_a: 2.0
  goal_tolerance: 0.3
  waypoint_tolerance: 0.6
loop:
  rate_hz: 100
link:
  # Loopback placeholder for a lone simulated robot; platoon-sim gives every
  # agent its own endpoints. On real robots see configs/amigobot.yaml.
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
