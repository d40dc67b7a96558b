# Packaged defaults. A profile in config/ overrides only what it changes (deep merge).
# Lengths in units of the upstream building height h, velocities in U_inf, times in h/U_inf.
profile: default

paths:
  data: data/default          # large artifacts (case, grid, blocks, index): git-ignored
  results: results/default    # checkpoints, evaluations, report
  manifest: data_manifest     # data_manifest/<profile>/<stage>.json

domain:
  x: [-2.0, 5.0]
  y: [0.0, 3.0]               # vertical, ground at y = 0
  z: [-1.0, 1.0]
  buildings:                  # axis-aligned boxes [[x0, x1], [y0, y1], [z0, z1]]
    - [[-0.25, 0.25], [0.0, 1.0], [-0.25, 0.25]]   # B1
    - [[1.25, 1.75], [0.0, 0.5], [-0.25, 0.25]]    # B2

snapshots:
  count: 300
  dt: 0.0875
  train: [0, 200]             # half-open snapshot index ranges
  test: [200, 300]

simulate:
  cells_per_h: 32             # lattice resolution (h/32: 224x96x64); see docs/simulate.md
  re_h: 10000.0               # U_inf h / nu
  u_lattice: 0.08             # U_inf in lattice units
  smagorinsky: 0.15
  sgs_model: smagorinsky      # smagorinsky (Cs above) | wale (vanishes at walls; Cw below; config/wale.yaml: the same flow statistics at h/32 for 2.6x the simulate time, docs/simulate.md)
  wale_cw: 0.5                # WALE constant Cw (dimensionless; Nicoud & Ducros 1999: 0.5)
  spinup: 10.0                # h/U_inf before the first saved snapshot
  inflow_model: sem           # sem: synthetic eddies on a rough-wall log law | fourier: Fourier modes on a power law (calm profile)
  inflow_ti: 0.18             # sem: sigma_u/U at y = inflow_ti_height (Lim et al. 2007: 18 % at the cube height); fourier: u'/U at the inlet
  inflow_ti_height: 1.0       # h: height where sem's inflow_ti holds
  inflow_z0: 0.0016667        # h: roughness length of the sem log law (h/z0 = 600, Lim et al. 2007)
  inflow_stress_ratios: [2.5, 1.25, 1.9]   # sem: (sigma_u, sigma_v, sigma_w)/u*, v vertical, w spanwise (neutral surface layer); -<u'v'> = u*^2
  boundary_layer_exponent: 0.142857   # fourier: 1/7 power law
  boundary_layer_delta: 3.0   # h: boundary-layer thickness (sem: log law and stresses end here; fourier: power law)
  inflow_length_scale: 0.5    # h: integral length of the inlet turbulence (sem: eddy half-size 0.5/0.75, capped at span/4)
  lx1: 6                      # GLL points per element edge in the written case
  element_cells: 8            # lattice cells per element edge (8 at h/32: 0.25 h elements)
  restart_every: 2000         # lattice steps between restart files
  seed: 0                     # inflow realisation (sem eddies, fourier modes)

grid:
  shape: [113, 49, 33]        # points along x, y, z (h/16 spacing over the domain)
  mpi_ranks: 2                # ranks for `mpiexec -n` in the Snakemake convert rule
  temporary: false            # true: Snakemake treats the grid as a temp() output and deletes it once decompose
                              # has written the blocks (the convert record says so; `data verify` expects it gone)

blocks:
  size: 10                    # cells per block edge (paper: 10)
  compression: null           # null | gzip | lzf (HDF5 filter; costs query-time I/O)

flow:
  k_neighbors: 8
  cache_precision: 3          # decimals of the quantised (t, position) cache key
  cache_size: 200000          # entries
  pool_mb: 1024               # in-memory block pool bound (LRU)
  dense_max_mb: 2048          # MB: a split up to this size (float32 T×nx×ny×nz×3) is loaded whole into memory for the env, Zermelo and evaluation; a larger one is read from the block pool (same numbers)
  mode: tricubic              # tricubic | trilinear

env:                          # UrbanFlowNav (urbannav_cli/env); lengths h, speeds U_inf, times h/U_inf, angles rad
  dt: 0.0875                  # Δt of one env step (= the snapshot spacing, paper)
  substeps: 40                # RK4 substeps per Δt; the flow is sampled at every RK4 stage (paper)
  max_steps: 100              # episode length limit → truncation (outcome 4, timeout) (paper)
  analytic_grid_shape: [57, 25, 17]   # grid (h/8) of the packaged analytic demo flow used when no dataset is given
  rays_elevation: 9           # ray elevations, evenly spaced over [-π/2, π/2] relative to the pitch (paper: 9)
  rays_azimuth: 5             # ray azimuths, evenly spaced over the full circle, 0 = the heading (paper: 5)
  ray_max_distance: 2.0       # sensor range; rays are reported as distance / this, in [0, 1]
  target_radius: 0.2          # R_target: success when ‖x − x_target‖ <= this, checked every substep
  speed_max: 2.0              # V_max: thrust V ∈ [-V_max, V_max] (paper)
  turn_max: 0.7853981633974483  # Δψ, Δϑ ∈ [-π/4, π/4] per step (paper)
  pitch_max: 1.5707963267948966   # ϑ is clipped to ±this after every substep (π/2: straight up/down)
  start_pitch_max: 0.5235987755982988  # start pitch uniform in ±this (π/6); start yaw uniform in [-π, π)
  flow_history: 8             # L: flow vectors at the UAV in the dict observation's flow_obs
  flow_patch_channels: 3      # C: components of (u, v, w) in flow_patch (first C of them)
  flow_patch_size: 5          # P: flow_patch is a P × P horizontal slice through the UAV
  flow_patch_spacing: 0.1     # spacing of the flow_patch points
  flow_obs_clip: 5.0          # flow_obs / flow_patch values are clipped to ±this (the Box bounds)
  start_box: [[-1.8, -0.6], [0.1, 1.5], [-0.8, 0.8]]   # start sampled uniformly here (before B1)
  target_box: [[2.2, 4.6], [0.1, 1.5], [-0.8, 0.8]]    # target sampled uniformly here (after B2)
  airspace:                   # several UAVs sharing one flow (docs/multi.md); n_uavs 1: every UAV flies alone, as before
    n_uavs: 1                 # N UAVs per airspace: they start on one snapshot, fly at the same times and see each other
    separation: 0.2           # two UAVs closer than this are in conflict; the rays see every other UAV as a sphere of this radius
    on_conflict: end          # end: a conflict ends both episodes (outcome 5, conflict; terminated), r_conflict once |
                              # penalty: r_conflict every step in conflict, the UAVs fly on
    conflict_penalty: -50.0   # r_conflict: the reward of a conflict (end) or of each step in conflict (penalty)
    neighbours: 0             # k ≤ N − 1: the k nearest UAVs' relative position and velocity in the observation; 0: none

reward:                       # the paper's "Reward function"; per-step terms unless marked terminal
  sigma: 10.0                 # σ: r_trans = σ (d_{t-1} − d_t)
  xi: 0.5                     # ξ: r_obs = −ξ exp(−β d_min), d_min the shortest ray (h)
  beta: 5.0                   # β
  r_free: 0.05                # R_free: r_free when the forward ray is unobstructed within the sensor range
  best_direction_coef: 0.06   # r_best = −coef (|Δψ*| + |Δϑ*|), offsets of the best free ray, when forward is blocked (paper 0.06)
  r_step: 0.05                # r_step = −this every step
  prox_coef: 0.2              # r_prox = −coef ‖u_g‖ when d_target <= prox_radius (paper 0.2)
  prox_radius: 1.0            # (paper 1)
  energy_coef: 0.2            # r_energy = −coef ‖u_g − u_flow(x_t)‖ (paper 0.2)
  target_bonus: 50.0          # terminal: target reached
  collision_penalty: -50.0    # terminal: building or ground hit
  out_of_bounds_penalty: -50.0  # terminal: left the domain
  near_target_bonus: 5.0      # terminal, any episode end: | d_target − R_target | < near_target_band
  near_target_band: 0.5       # (paper 0.5)

agents:
  seeds: [0]
  variants:                   # name -> what `urbannav train --variant NAME` trains (urbannav_cli/agents/variants.py)
    lstm: {arch: lstm, label: "PPO+LSTM"}                  # arch: lstm | gtrxl | flow-gtrxl | mlp; label: report name
    gtrxl: {arch: gtrxl, label: "PPO+GTrXL"}               # optional seeds: [..] (default agents.seeds) and
    flow-gtrxl: {arch: flow-gtrxl, label: "Flow-aware PPO+GTrXL"}   # set: {..} (deep-merged into agents for this variant)
  train_variants: null        # null: the workflow trains every agents.variants entry; else a list of names
  torch_threads: 1           # torch CPU threads per training run (the env's numba uses the rest)
  device: cpu                # where the PPO update (and its copy of the policy) runs: cpu | cuda | auto (cuda if
                             # available); rollouts always act with a CPU copy of the policy on the CPU env
  ppo:
    num_envs: 64               # 64 x 64 = 4096 steps per iteration
    num_steps: 64
    total_timesteps: 1000000   # same budget for every variant
    learning_rate: 6.0e-4      # 3e-4 until Dec 24 2026 (with 10 epochs); at 4 epochs 3e-4 moved the policy half as far
                               # per iteration and learnt slower. 1e-3 with 10 x 8 minibatches collapsed the entropy
    anneal_lr: false
    gamma: 0.99
    gae_lambda: 0.95
    num_minibatches: 4         # 4 x 4 = 16 gradient steps of 1024 samples per 4096-step rollout
    update_epochs: 4           # 10 until Dec 24 2026. 4 (at lr 6e-4) keeps the study's test success and env steps to
                               # 0.95 training success, at 2.5x less update work; 4 x 2 minibatches and 4 x 4 at lr 3e-4
                               # learnt slower (results/recipe-speed/README.md, docs/agents.md)
    clip_coef: 0.2
    clip_vloss: false
    ent_coef: 0.0
    ent_coef_final: 0.0
    vf_coef: 0.5
    max_grad_norm: 0.5
    norm_adv: true
    norm_obs: true
    norm_reward: true         # divide rewards by the running std of the discounted return
    bootstrap_truncation: true  # time-limit ends get gamma * V(final obs)
    log_std_init: 0.0         # initial log std of the Gaussian policy, in normalised action units
    thrust_init: 0.5          # initial mean thrust of the policy, V/V_max (the thrust bias of the mean head). 0 (CleanRL's
                              # init) left most seeds in a drift basin at low thrust; 0.5 solved 7 of 7 probe runs (docs/agents.md)
    critic: separate          # separate: the value has its own MLP of the observation + detached memory features
    feedforward_skip: true    # heads read [memory output, observation encoding]; false: the memory output only
    checkpoint_every: 10
  lstm:
    hidden_size: 64           # LSTM hidden units
    encoder_dim: 64           # width of the MLP observation encoder in front of the LSTM
  gtrxl:
    num_transformer_units: 1
    attention_dim: 32          # 64 doubled the transformer update cost (flow-gtrxl 2.1 s vs 1.1 s per update)
    attention_num_heads: 2
    attention_memory_inference: 16
    init_gru_gate_bias: 2.0
  mlp:
    encoder_dim: 64           # width of the memoryless MLP policy's 2-layer tanh encoder (= agents.lstm.encoder_dim)
  flow_gtrxl:
    aux_coef: 0.1             # lambda
    temperature: 0.1          # tau
    projection_dim: 32
    flow_input: simulated     # what fills flow_obs/flow_patch: simulated (the flow at the UAV) | zero (both zeroed)
                              # | shuffle (permuted between the UAVs of the batch each step) | onboard (flow history =
                              # ground minus commanded air velocity over each step, U_inf; no patch). docs/agents.md

zermelo:
  n_control_points: 8         # B-spline control points per control (yaw change, pitch change, thrust)
  control_weights: [0.01, 0.01, 0.01]   # diag(R) over (yaw rate, pitch rate, thrust)
  obstacle_alpha: 1.0         # phi_obs = sum_i alpha exp(-beta d_i) over buildings and ground
  obstacle_beta: 8.0
  kappa: 20.0                 # terminal cost weight
  collision_weight: 10000.0   # penalty method: w (margin - d)^2 inside the margin / outside the domain
  collision_margin: 0.05      # h
  substeps: 4                 # RK4 substeps per env step in the planner's rollout (env: 40)
  replan_every: 5             # zermelo-mpc: re-plan every k env steps
  max_iterations: 200         # SLSQP iterations per start, cold start (exact gradients)
  warm_iterations: 10         # SLSQP iterations, warm-started re-plan (zermelo-mpc)
  ftol: 1.0e-4                # SLSQP: converged when J changes by less than this (J is ~2 for a typical pair)
  starts: 2                   # cold starts optimised per plan, lowest initial cost first (of straight, over, left, right, under)
  fallback_starts: 5          # when none of those ends feasible: further cold starts, same order, up to this many in all, until one does (receding-horizon re-plans: none)
  seed: 0                     # draws the one frozen planning snapshot of each pair
  threads: 2                  # plans solved in parallel

evaluate:
  n_pairs: 1000
  seed: 12345
  n_trajectories: 8           # episodes whose positions are saved for the report's pictures
  sensor_noise:               # observation noise (urbannav_cli/env/noise.py); all 0 = exact sensors (nominal)
    rays: 0.0                 # ray readings + uniform noise in ±this (fraction of env.ray_max_distance), clipped to [0, 1]
    position: 0.0             # h: Gaussian s.d. per axis of the position the observation is computed from
    velocity: 0.0             # U_inf: Gaussian s.d. on every sensed flow velocity (flow_obs, flow_patch)
    seed: 0                   # seed of the noise RNG (its own numpy default_rng, apart from the episode draws)
  wind_scale: 1.0             # the whole flow field u(x, t) (mean and fluctuations) multiplied by this
  conditions:                 # zero-shot conditions: `urbannav evaluate --condition NAME` merges NAME's keys over evaluate
    noise: {sensor_noise: {rays: 0.05, position: 0.05, velocity: 0.05}}   # noisy sensors (values above)
    wind: {wind_scale: 1.2}   # a 20 % stronger wind (the whole field scaled, so its gusts too)
    # a condition may also name `regime: config/regimes/NAME.yaml`: the trained agents then fly that
    # profile's env section (V_max, boxes, max_steps) zero-shot, in the same flow and reward
  zero_shot: []               # the conditions the workflow evaluates every method in (names of evaluate.conditions)
  realisation_seed: null      # int: the workflow also simulates {paths.data}-seed<N> with simulate.seed N and evaluates every method there
  airspace:                   # evaluation against N (`urbannav evaluate-airspace`, docs/multi.md): fixed sets drawn on the test split
    n_uavs_list: [1, 2, 4, 8] # N: UAVs of one airspace, a set per N (each N must fit env.start_box at env.airspace.separation)
    n_airspaces: 100          # airspaces per set: N x this UAV-episodes (seed evaluate.seed; N = 1 is the first pairs of the single-UAV protocol)
    alone_runs: null          # a train folder of runs made alone in this env (another profile's), flown zero-shot by the workflow

influence:                    # flow-influence diagnostic (urbannav influence; urbannav_cli/evaluate/influence.py)
  uniform_wind: [1.0, 0.0, 0.0]   # U_inf (u, v, w): the "uniform wind" flow variant; the inlet free stream U_inf = 1 along +x
  agent_flows: [time_mean, still]  # flow variants the trained agents fly besides the real flow (time_mean, uniform, still)

report:
  moving_average: 200         # episodes in the moving averages of the learning curves
