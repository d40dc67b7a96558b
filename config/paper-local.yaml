# Paper-local profile: the paper's shape on one machine (issue 14), exercised for real rather than
# only planned: the embedded turbulent LES at h/32 (the default's Re_h 1e4 flow), converted to the
# paper's 250^3 grid, decomposed into 10^3-cell blocks and indexed, a short training of each
# variant, the full evaluation protocol and the report.
#   snakemake --cores 2 --configfile config/paper-local.yaml
#
# Disk (per snapshot; the numbers come from the formats, docs/architecture.md "File formats"):
#   case   2688 elements x 6^3 GLL points x (u, v, w, p) float32        =   9.3 MB
#   grid   250^3 points x (3 float32 + 1 uint8)                         = 203.1 MB
#   blocks 25^3 blocks x 14^3 padded points x 3 float32                 = 514.5 MB
# 48 snapshots: case 0.45 GB + grid 9.75 GB + blocks 24.7 GB = 34.9 GB at the peak (while decompose
# runs), then 25.1 GB once Snakemake deletes the grid (grid.temporary: a temp() output, recorded in
# the convert manifest record). 60 snapshots would peak at 43.6 GB, over the 40 GB budget.
# Memory: convert peaks at ~1.5 GB per rank (measured, benchmarks/bench_convert.py --paper-local);
# training flies on the block pool (flow.pool_mb below) instead of its 5.7 GB dense train split;
# evaluation and Zermelo hold the 2.9 GB test split dense (flow.dense_max_mb below: the clairvoyant
# Zermelo model needs it); the influence diagnostic, which would hold 3 copies of it, flies on the pool.
# Wall time per stage and peak RSS: the report's "Wall time per stage" table (Snakemake benchmarks).
profile: paper-local
paths:
  data: data/paper-local
  results: results/paper-local
snapshots:
  count: 48
  train: [0, 32]            # 2/3 : 1/3, as the paper's 200 : 100 of 300
  test: [32, 48]
grid:
  shape: [250, 250, 250]
  mpi_ranks: 2
  temporary: true
blocks:
  size: 10
flow:
  # 3 GB: the flow-aware agent's 64 UAVs need 2.07 GB of 10^3-cell blocks in one step here (their flow
  # patches widen each neighbourhood), more than a 2 GB pool; the flat-observation agents fit 2 GB.
  pool_mb: 3072
  # The test split is 16 x 178.8 MB = 2861 MB. The clairvoyant Zermelo model needs a whole split in
  # memory (it is refused on the block pool, with a one-line error naming this key), so the test split
  # is loaded dense here; the train split (32 snapshots, 5722 MB) stays on the block pool: training
  # flies on blocks, and so does the influence diagnostic (3 x 2861 MB > this; same bits either way).
  dense_max_mb: 3072
agents:
  seeds: [0]
  ppo:
    num_envs: 64
    num_steps: 64
    update_epochs: 10        # the recipe of the committed runs (the default before Dec 24 2026)
    learning_rate: 3.0e-4
    num_minibatches: 4
    total_timesteps: 65536   # 16 iterations of 4096 steps per variant: exercises the shape and measures
                             # SPS, RSS and the pool's hit rate (the block pool runs ~160 env steps/s at
                             # 250^3); far too short to learn
