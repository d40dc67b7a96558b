# The embedded default profile: `snakemake --cores 2` runs this one.
# Everything not stated here comes from urbannav_cli/common/defaults.yaml.
profile: default
paths:
  data: data/default
  results: results/default
