# Simulation Study B of the paper (Sec. 5.2): 3 Pioneer 3-DX in Gazebo.
robot:
  id: r0
  fleet: sim
  role: follower
  predecessor: leader
geometry:
  radius: 0.225
  predecessor_radius: 0.225
  half_wheelbase: 0.1905      # Pioneer 3-DX: 381 mm wheel base
  max_wheel_speed: 1.2        # P3-DX max 1.2 m/s; the diamond below is stricter
controller:
  d_des: 1.0
  d_col: 0.5
  d_con: 12.0
  beta_con: 0.6929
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
  zeta_beta: 0.588965         # 0.85 beta_con
leader:
  cruise_speed: 0.5           # "the commanded speed of the leader robot"
loop:
  rate_hz: 50
link:
  # Loopback placeholder for a lone simulated robot; platoon-sim gives every
  # agent its own endpoints. On real robots see configs/amigobot.yaml.
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
