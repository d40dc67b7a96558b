"""The training-variant registry (``agents.variants`` in the config; docs/agents.md).

Kept free of torch (it lives in ``common``): the Snakefile, ``evaluate`` and ``report`` read it
without importing the agents package; :mod:`urbannav_cli.agents.variants` re-exports it.

``agents.variants`` maps a variant *name* (what ``urbannav train --variant NAME`` trains, the
``<name>_s<seed>`` of its run directory and evaluation table) to

- ``arch``: the network family, one of :data:`ARCHS`;
- ``label``: its display name in the report and figures;
- ``seeds`` (optional): the seeds the workflow trains for it (default ``agents.seeds``);
- ``set`` (optional): overrides deep-merged into the ``agents`` section for this variant only.

Every list of variants in the code (workflow, evaluate, report) comes from these three functions.
"""

from __future__ import annotations

from .config import deep_merge
from .errors import fail

ARCHS = ("lstm", "gtrxl", "flow-gtrxl", "mlp")


def variant_names(cfg: dict) -> list[str]:
    """The registered variant names, in the config's order."""
    return list(cfg["agents"].get("variants", {}))


def _entry(cfg: dict, name: str) -> dict:
    variants = cfg["agents"].get("variants", {})
    if name not in variants:
        fail(f"agents.variants: no variant {name!r} (registered: {', '.join(variants) or 'none'})")
    return variants[name]


def resolve_variant(cfg: dict, name: str) -> tuple[str, dict]:
    """(arch, agents section with the variant's ``set`` overrides deep-merged in) of variant ``name``."""
    entry = _entry(cfg, name)
    arch = entry.get("arch")
    if arch not in ARCHS:
        fail(f"agents.variants.{name}.arch: expected one of {', '.join(ARCHS)}, got {arch!r}")
    return arch, deep_merge(cfg["agents"], entry.get("set") or {})


def variant_label(cfg: dict, name: str) -> str:
    """The display name of variant ``name`` (its ``label``, else the name)."""
    return str(_entry(cfg, name).get("label", name))


def variant_seeds(cfg: dict, name: str) -> list[int]:
    """The seeds the workflow trains for variant ``name`` (its ``seeds``, else ``agents.seeds``)."""
    return [int(s) for s in _entry(cfg, name).get("seeds", cfg["agents"]["seeds"])]


def train_variants(cfg: dict) -> list[str]:
    """The variants the workflow trains: ``agents.train_variants`` when set, else every registered one."""
    names = variant_names(cfg)
    chosen = cfg["agents"].get("train_variants")
    if chosen is None:
        return names
    unknown = [n for n in chosen if n not in names]
    if unknown:
        fail(f"agents.train_variants: {', '.join(map(repr, unknown))} not in agents.variants ({', '.join(names)})")
    return list(chosen)
