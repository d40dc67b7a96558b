"""The variant registry, where the agents package reads it (implementation: :mod:`urbannav_cli.common.variants`,
torch-free so the workflow, evaluate and report can use it without importing torch)."""

from ..common.variants import ARCHS, resolve_variant, train_variants, variant_label, variant_names, variant_seeds

__all__ = ["ARCHS", "resolve_variant", "train_variants", "variant_label", "variant_names", "variant_seeds"]
