"""The training-variant registry, as the agents code and its callers use it:
``resolve_variant(cfg, name) -> (arch, agents_cfg)``, ``variant_names(cfg)``, ``variant_label(cfg, name)``.

The functions are defined in :mod:`urbannav_cli.common.variants` (torch-free, so the config loader,
the Snakefile, evaluate and report can use them without importing torch) and re-exported here unchanged,
with :data:`~urbannav_cli.common.vocabulary.ARCHS`.
"""

from ..common.variants import (FLOW_INPUTS, check_variants, flow_input, resolve_variant, train_variants, variant_config,
                               variant_label, variant_names, variant_seeds)
from ..common.vocabulary import ARCHS

__all__ = ["ARCHS", "FLOW_INPUTS", "check_variants", "flow_input", "resolve_variant", "train_variants",
           "variant_config", "variant_label", "variant_names", "variant_seeds"]
