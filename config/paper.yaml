# Paper profile: a user's Nek5000 case on a cluster, 250^3 grid, paper-length training, >= 3 seeds.
# Point paths.case at your Nek5000 series file (<case>.nek5000); `simulate` is then skipped.
profile: paper
paths:
  data: data/paper
  results: results/paper
  case: /path/to/your/case/urban.nek5000
grid:
  shape: [250, 250, 250]
  mpi_ranks: 32
blocks:
  size: 10
flow:
  pool_mb: 2048
  # The test split (100 snapshots of 250^3: 17.9 GB) is held dense by evaluation and Zermelo (~26 GB
  # jobs): the clairvoyant Zermelo model plans in the whole time-resolved split and is refused on the
  # block pool. The train split (200 snapshots: 35.8 GB) stays on the pool, and so does the influence
  # diagnostic (its dense path would hold 3 copies of the test split; on the pool its steady variants
  # are one snapshot's blocks).
  dense_max_mb: 20480
agents:
  seeds: [0, 1, 2]
  ppo:
    num_envs: 64
    num_steps: 256
    total_timesteps: 20000000
  lstm:
    hidden_size: 256
  gtrxl:
    num_transformer_units: 2
    attention_dim: 128
    attention_num_heads: 4
    attention_memory_inference: 32
