profile: exp-base
paths: {data: data/default, results: results/recipe}
agents:
  variants:
    mlp: {arch: mlp, label: "PPO+MLP (no memory)", seeds: [0, 1, 2, 3, 4]}
  ppo: {ent_coef: 0.0, ent_coef_final: 0.0, update_epochs: 10, num_minibatches: 4, learning_rate: 3.0e-4, thrust_init: 0.0}
