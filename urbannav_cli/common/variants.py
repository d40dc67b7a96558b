"""The training-variant registry (``agents.variants`` in the config): one source of truth for what
``urbannav train --variant NAME`` trains, which seeds the workflow trains it with, and its label.

An entry is ``NAME: {arch, label[, seeds][, set]}``:

- ``arch``: the network family, one of :data:`~urbannav_cli.common.vocabulary.ARCHS`
  (:func:`urbannav_cli.agents.networks.make_agent`);
- ``label``: the display name of the report and the figures;
- ``seeds``: the seeds the workflow trains (default ``agents.seeds``);
- ``set``: overrides deep-merged into the ``agents`` section for this variant only (e.g.
  ``{flow_gtrxl: {aux_coef: 0.0}}``); the merged section is checked against the schema's ``agents``
  section and is what the variant's checkpoint records.

Every caller (train, evaluate, the workflow, the report) reads the registry through
:func:`resolve_variant`, :func:`variant_names`, :func:`variant_label` and :func:`variant_seeds`,
imported from :mod:`urbannav_cli.agents.variants` (the same functions). They live here, in
``common``, because they import neither torch nor the env: the config loader checks every entry
(:func:`check_variants`) and the Snakefile reads the names without importing torch (importing
anything under ``urbannav_cli.agents`` imports torch through the package's ``__init__``).
"""

from __future__ import annotations

from .config import _schema, deep_merge
from .errors import fail
from .vocabulary import Arch
FLOW_INPUTS = ("simulated", "zero", "shuffle", "onboard")


def _registry(cfg: dict) -> dict:
    return cfg["agents"]["variants"]


def variant_names(cfg: dict) -> list[str]:
    """The names of ``agents.variants``, in config order (the defaults' three first)."""
    return list(_registry(cfg))


def _entry(cfg: dict, name: str) -> dict:
    registry = _registry(cfg)
    if name not in registry:
        fail(f"--variant: {name!r} is not in agents.variants; expected one of {', '.join(registry)}")
    return registry[name]


def variant_label(cfg: dict, name: str) -> str:
    """The display label of variant ``name`` (e.g. ``"PPO+LSTM"``)."""
    return str(_entry(cfg, name).get("label", name))


def variant_seeds(cfg: dict, name: str) -> list[int]:
    """The seeds the workflow trains ``name`` with: its ``seeds``, else ``agents.seeds``."""
    entry = _entry(cfg, name)
    return [int(s) for s in entry.get("seeds", cfg["agents"]["seeds"])]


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


def merged_agents(cfg: dict, name: str, entry: dict) -> dict:
    """``cfg["agents"]`` with the entry's ``set`` deep-merged in, checked against the schema's
    ``agents`` section (one-line error naming ``agents.variants.NAME.set.KEY``)."""
    import jsonschema

    agents = deep_merge(cfg["agents"], entry.get("set") or {})
    schema = _schema()["properties"]["agents"]
    errors = sorted(jsonschema.Draft202012Validator(schema).iter_errors(agents),
                    key=lambda e: [str(p) for p in e.absolute_path])
    if errors:
        err = errors[0]
        path = [str(p) for p in err.absolute_path]
        if err.validator == "additionalProperties":
            extra = sorted(set(err.instance) - set(err.schema.get("properties", {})))
            fail(f"agents.variants.{name}.set.{'.'.join(path + extra[:1])}: unknown key")
        fail(f"agents.variants.{name}.set.{'.'.join(path) or '<agents>'}: {err.message}")
    if "variants" in (entry.get("set") or {}):
        fail(f"agents.variants.{name}.set.variants: a variant cannot change the registry")
    return agents


def resolve_variant(cfg: dict, name: str) -> tuple[str, dict]:
    """``(arch, agents_cfg)`` of variant ``name``: its network family and the ``agents`` section it
    trains with (the profile's, with the variant's ``set`` merged in). An unknown name is refused with
    a one-line error listing the registry's names; so is a ``flow_input`` other than ``simulated``
    on an arch without flow inputs."""
    entry = _entry(cfg, name)
    arch, agents = str(entry["arch"]), merged_agents(cfg, name, entry)
    if arch != Arch.FLOW_GTRXL and flow_input(agents) != "simulated":
        fail(f"agents.variants.{name}: flow_input {flow_input(agents)!r} needs arch flow-gtrxl (arch is {arch})")
    return arch, agents


def variant_config(cfg: dict, name: str) -> tuple[str, dict]:
    """``(arch, cfg')``: :func:`resolve_variant` with ``cfg'`` the full config whose ``agents``
    section is the variant's merged one (what the networks, the PPO core and the env read)."""
    arch, agents = resolve_variant(cfg, name)
    return arch, {**cfg, "agents": agents}


def check_variants(cfg: dict) -> None:
    """Resolve every registry entry (a bad ``set`` is refused when the config is loaded)."""
    for name in variant_names(cfg):
        resolve_variant(cfg, name)


def flow_input(agents_cfg: dict) -> str:
    """``agents.flow_gtrxl.flow_input`` of an agents section; ``simulated`` for sections written
    before the key existed (the checkpoints of results/default), which is what they trained with."""
    # fallback for old checkpoints only: their model_cfg predates the key (they trained on the simulated flow)
    return str(agents_cfg.get("flow_gtrxl", {}).get("flow_input", "simulated"))
