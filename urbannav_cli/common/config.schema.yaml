$schema: "https://json-schema.org/draft/2020-12/schema"
description: >-
  urbannav profile (config/*.yaml merged over urbannav_cli/common/defaults.yaml). Strict: every
  mapping rejects keys it does not list (additionalProperties: false), so a typo is an error;
  every leaf of defaults.yaml is typed here (tests/test_common.py checks both).
type: object
additionalProperties: false
required: [profile, paths, domain, snapshots, simulate, grid, blocks, flow, env, reward, agents, zermelo, evaluate]
properties:
  profile: {type: string, pattern: "^[A-Za-z0-9_-]+$"}
  paths:
    type: object
    additionalProperties: false
    required: [data, results, manifest]
    properties:
      data: {type: string}
      results: {type: string}
      manifest: {type: string}
      case: {type: string, description: "a user's Nek5000 series file; when set, simulate is skipped"}
  domain:
    type: object
    additionalProperties: false
    required: [x, y, z, buildings]
    properties:
      x: {$ref: "#/definitions/interval"}
      y: {$ref: "#/definitions/interval"}
      z: {$ref: "#/definitions/interval"}
      buildings:
        type: array
        items: {type: array, minItems: 3, maxItems: 3, items: {$ref: "#/definitions/interval"}}
  snapshots:
    type: object
    additionalProperties: false
    required: [count, dt, train, test]
    properties:
      count: {type: integer, minimum: 4}
      dt: {type: number, exclusiveMinimum: 0}
      train: {$ref: "#/definitions/index_range"}
      test: {$ref: "#/definitions/index_range"}
  simulate:
    type: object
    additionalProperties: false
    properties:
      cells_per_h: {type: integer, minimum: 2}
      re_h: {type: number, exclusiveMinimum: 0}
      u_lattice: {type: number, exclusiveMinimum: 0, maximum: 0.3}
      spinup: {type: number, minimum: 0}
      inflow_ti: {type: number, minimum: 0}
      inflow_model: {enum: [fourier, sem]}
      inflow_ti_height: {type: number, exclusiveMinimum: 0}
      inflow_z0: {type: number, exclusiveMinimum: 0}
      inflow_stress_ratios: {type: array, minItems: 3, maxItems: 3, items: {type: number, exclusiveMinimum: 0}}
      lx1: {type: integer, minimum: 2, maximum: 16}
      element_cells: {type: integer, minimum: 1}
      smagorinsky: {type: number, minimum: 0}
      sgs_model: {enum: [smagorinsky, wale]}
      wale_cw: {type: number, minimum: 0}
      boundary_layer_exponent: {type: number, exclusiveMinimum: 0}
      boundary_layer_delta: {type: number, exclusiveMinimum: 0}
      inflow_length_scale: {type: number, exclusiveMinimum: 0}
      restart_every: {type: integer, minimum: 1}
      seed: {type: integer, minimum: 0}
  grid:
    type: object
    additionalProperties: false
    required: [shape]
    properties:
      shape: {type: array, minItems: 3, maxItems: 3, items: {type: integer, minimum: 4}}
      mpi_ranks: {type: integer, minimum: 1}
      temporary: {type: boolean}
  blocks:
    type: object
    additionalProperties: false
    required: [size]
    properties:
      size: {type: integer, minimum: 2}
      compression: {enum: [null, gzip, lzf]}
  flow:
    type: object
    additionalProperties: false
    properties:
      k_neighbors: {type: integer, minimum: 1}
      cache_precision: {type: integer, minimum: 0}
      cache_size: {type: integer, minimum: 0}
      pool_mb: {type: number, exclusiveMinimum: 0}
      dense_max_mb: {type: number, minimum: 0}
      mode: {enum: [tricubic, trilinear]}
  env:
    type: object
    additionalProperties: false
    properties:
      substeps: {type: integer, minimum: 1}
      max_steps: {type: integer, minimum: 1}
      rays_elevation: {type: integer, minimum: 1}
      rays_azimuth: {type: integer, minimum: 1}
      flow_history: {type: integer, minimum: 1}
      flow_patch_size: {type: integer, minimum: 1}
      dt: {type: number, exclusiveMinimum: 0}
      ray_max_distance: {type: number, exclusiveMinimum: 0}
      target_radius: {type: number, exclusiveMinimum: 0}
      speed_max: {type: number, exclusiveMinimum: 0}
      turn_max: {type: number, exclusiveMinimum: 0}
      pitch_max: {type: number, exclusiveMinimum: 0, maximum: 1.5707963267948966}
      start_pitch_max: {type: number, minimum: 0}
      flow_patch_channels: {type: integer, minimum: 1, maximum: 3}
      flow_patch_spacing: {type: number, exclusiveMinimum: 0}
      flow_obs_clip: {type: number, exclusiveMinimum: 0}
      analytic_grid_shape: {type: array, minItems: 3, maxItems: 3, items: {type: integer, minimum: 4}}
      start_box: {type: array, minItems: 3, maxItems: 3, items: {type: array, minItems: 2, maxItems: 2, items: {type: number}}}
      target_box: {type: array, minItems: 3, maxItems: 3, items: {type: array, minItems: 2, maxItems: 2, items: {type: number}}}
      airspace:
        type: object
        additionalProperties: false
        properties:
          n_uavs: {type: integer, minimum: 1}
          separation: {type: number, exclusiveMinimum: 0}
          on_conflict: {enum: [end, penalty]}
          conflict_penalty: {type: number}
          neighbours: {type: integer, minimum: 0}
  reward:
    type: object
    additionalProperties: false
    properties:
      sigma: {type: number}
      xi: {type: number}
      beta: {type: number}
      r_free: {type: number}
      best_direction_coef: {type: number}
      r_step: {type: number}
      prox_coef: {type: number}
      prox_radius: {type: number, minimum: 0}
      energy_coef: {type: number}
      target_bonus: {type: number}
      collision_penalty: {type: number}
      out_of_bounds_penalty: {type: number}
      near_target_bonus: {type: number}
      near_target_band: {type: number, minimum: 0}
  agents:
    type: object
    additionalProperties: false
    required: [seeds, ppo]
    properties:
      seeds: {type: array, minItems: 1, items: {type: integer, minimum: 0}}
      device: {enum: [auto, cpu, cuda]}
      train_variants: {type: [array, "null"], items: {type: string}}
      ppo:
        type: object
        additionalProperties: false
        properties:
          num_envs: {type: integer, minimum: 1}
          num_steps: {type: integer, minimum: 1}
          total_timesteps: {type: integer, minimum: 1}
          learning_rate: {type: number, exclusiveMinimum: 0}
          anneal_lr: {type: boolean}
          gamma: {type: number, minimum: 0, maximum: 1}
          gae_lambda: {type: number, minimum: 0, maximum: 1}
          num_minibatches: {type: integer, minimum: 1}
          update_epochs: {type: integer, minimum: 1}
          clip_coef: {type: number, exclusiveMinimum: 0}
          clip_vloss: {type: boolean}
          ent_coef: {type: number, minimum: 0}
          ent_coef_final: {type: number, minimum: 0}
          vf_coef: {type: number, minimum: 0}
          max_grad_norm: {type: number, exclusiveMinimum: 0}
          norm_adv: {type: boolean}
          norm_obs: {type: boolean}
          norm_reward: {type: boolean}
          bootstrap_truncation: {type: boolean}
          log_std_init: {type: number}
          thrust_init: {type: number, minimum: -1, maximum: 1}
          critic: {enum: [shared, separate]}
          feedforward_skip: {type: boolean}
          checkpoint_every: {type: integer, minimum: 1}
      lstm:
        type: object
        additionalProperties: false
        required: [hidden_size, encoder_dim]
        properties:
          hidden_size: {type: integer, minimum: 1}
          encoder_dim: {type: integer, minimum: 1}
      gtrxl:
        type: object
        additionalProperties: false
        required: [num_transformer_units, attention_dim, attention_num_heads, attention_memory_inference, init_gru_gate_bias]
        properties:
          num_transformer_units: {type: integer, minimum: 1}
          attention_dim: {type: integer, minimum: 1}
          attention_num_heads: {type: integer, minimum: 1}
          attention_memory_inference: {type: integer, minimum: 1}
          init_gru_gate_bias: {type: number}
      flow_gtrxl:
        type: object
        additionalProperties: false
        required: [aux_coef, temperature, projection_dim, flow_input]
        properties:
          aux_coef: {type: number, minimum: 0}
          temperature: {type: number, exclusiveMinimum: 0}
          projection_dim: {type: integer, minimum: 1}
          flow_input: {enum: [simulated, zero, shuffle, onboard]}
      mlp:
        type: object
        additionalProperties: false
        required: [encoder_dim]
        properties:
          encoder_dim: {type: integer, minimum: 1}
      variants:
        type: object
        minProperties: 1
        propertyNames: {pattern: "^[a-z0-9][a-z0-9-]*$"}
        additionalProperties:
          type: object
          additionalProperties: false
          required: [arch, label]
          properties:
            arch: {enum: [lstm, gtrxl, flow-gtrxl, mlp]}
            label: {type: string, minLength: 1}
            seeds: {type: array, minItems: 1, items: {type: integer, minimum: 0}}
            set: {type: object, description: "deep-merged into the agents section for this variant (checked against it)"}
      torch_threads: {type: integer, minimum: 1}
  zermelo:
    type: object
    additionalProperties: false
    properties:
      n_control_points: {type: integer, minimum: 4}
      control_weights: {type: array, minItems: 3, maxItems: 3, items: {type: number, minimum: 0}}
      obstacle_alpha: {type: number, minimum: 0}
      obstacle_beta: {type: number, exclusiveMinimum: 0}
      kappa: {type: number, exclusiveMinimum: 0}
      collision_weight: {type: number, minimum: 0}
      collision_margin: {type: number, minimum: 0}
      substeps: {type: integer, minimum: 1}
      replan_every: {type: integer, minimum: 1}
      max_iterations: {type: integer, minimum: 1}
      warm_iterations: {type: integer, minimum: 1}
      ftol: {type: number, exclusiveMinimum: 0}
      starts: {type: integer, minimum: 1, maximum: 5}
      fallback_starts: {type: integer, minimum: 1, maximum: 5}
      seed: {type: integer}
      threads: {type: integer, minimum: 1}
  evaluate:
    type: object
    additionalProperties: false
    properties:
      n_pairs: {type: integer, minimum: 1}
      seed: {type: integer}
      n_trajectories: {type: integer, minimum: 0}
      sensor_noise: {$ref: "#/definitions/sensor_noise"}
      wind_scale: {type: number, exclusiveMinimum: 0, description: "factor on the whole flow field"}
      conditions:
        type: object
        propertyNames: {pattern: "^[a-z][a-z0-9-]*$"}
        additionalProperties:
          type: object
          additionalProperties: false
          properties:
            sensor_noise: {$ref: "#/definitions/sensor_noise"}
            wind_scale: {type: number, exclusiveMinimum: 0}
            regime: {type: string, minLength: 1, description: "a profile YAML whose env section the agents fly"}
      zero_shot: {type: array, items: {type: string}}
      realisation_seed: {type: [integer, "null"], minimum: 0}
      airspace:
        type: object
        additionalProperties: false
        required: [n_uavs_list, n_airspaces]
        properties:
          n_uavs_list: {type: array, minItems: 1, uniqueItems: true, items: {type: integer, minimum: 1},
                        description: "UAVs of one airspace, a set per N"}
          n_airspaces: {type: integer, minimum: 1, description: "airspaces per set"}
          alone_runs: {type: [string, "null"], minLength: 1, description: "train folder of runs made alone"}
  influence:
    type: object
    additionalProperties: false
    properties:
      uniform_wind: {type: array, minItems: 3, maxItems: 3, items: {type: number}, description: "U_inf"}
      agent_flows: {type: array, items: {enum: [time_mean, uniform, still]}}
  report:
    type: object
    additionalProperties: false
    properties:
      moving_average: {type: integer, minimum: 1}
definitions:
  sensor_noise:
    type: object
    additionalProperties: false
    properties:
      rays: {type: number, minimum: 0, description: "fraction of the ray range (uniform half-width)"}
      position: {type: number, minimum: 0, description: "h (Gaussian s.d.)"}
      velocity: {type: number, minimum: 0, description: "U_inf (Gaussian s.d.)"}
      seed: {type: integer}
  interval: {type: array, minItems: 2, maxItems: 2, items: {type: number}}
  index_range: {type: array, minItems: 2, maxItems: 2, items: {type: integer, minimum: 0}}
