"""Load and validate a profile YAML (``config/*.yaml``) against the packaged
``urbannav_cli/common/config.schema.yaml`` (docs/architecture.md, "Configuration").

A config is a plain nested ``dict``. ``load_config`` fills defaults from the packaged
``urbannav_cli/common/defaults.yaml`` (deep-merged under the profile), so a profile only states
what it changes. Sections are owned by the stage of the same name (``simulate``, ``grid``,
``blocks``, ``flow``, ``env``, ``reward``, ``agents``, ``zermelo``, ``evaluate``, ``report``).

Validation is strict: the schema rejects unknown keys and wrong types at every level, YAML files
with a repeated key are refused (:func:`read_yaml`), and :func:`check_cross_fields` enforces the
rules a JSON schema cannot state (snapshot splits, minibatch divisibility, attention heads).
Every failure is one line naming the file and the dotted key.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from .errors import UrbannavError, fail

SCHEMA_PATH = Path(__file__).resolve().parent / "config.schema.yaml"
_SafeLoader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's parser where PyYAML was built with it


class UniqueKeyLoader(_SafeLoader):
    """A ``yaml.SafeLoader`` that refuses a mapping with the same key twice (PyYAML keeps the last).
    On libyaml's C parser where PyYAML has it (``CSafeLoader``: the same documents, ~3× less CPU to
    parse the defaults, the schema and a profile at every command's start), else the Python one."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                mark = key_node.start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} at line {mark.line + 1}, column {mark.column + 1}", mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str, source: str):
    """Parse YAML ``text`` with :class:`UniqueKeyLoader`; one-line error naming ``source``."""
    try:
        return yaml.load(text, Loader=UniqueKeyLoader)  # UniqueKeyLoader is a SafeLoader
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None)
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None and "line" not in str(problem) else ""
        detail = f"{problem}{where}" if problem else str(exc).splitlines()[0]
        fail(f"{source}: not valid YAML ({detail})")


def read_yaml(path: str | Path) -> dict:
    """A YAML mapping from ``path``: one-line error when missing, a directory, not YAML, a repeated
    key, or not a mapping at the top level."""
    path = Path(path)
    if path.is_dir():
        fail(f"{path}: is a directory, expected a YAML config file")
    if not path.exists():
        fail(f"{path}: config file not found")
    data = parse_yaml(path.read_text(), str(path))
    if not isinstance(data, dict):
        fail(f"{path}: expected a mapping at the top level")
    return data


def deep_merge(base: dict, over: dict) -> dict:
    """Return ``base`` updated recursively with ``over`` (neither is modified)."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def defaults() -> dict:
    """The packaged defaults (``urbannav_cli/common/defaults.yaml``), a fresh copy on every call."""
    text = resources.files("urbannav_cli").joinpath("common/defaults.yaml").read_text()
    return parse_yaml(text, "urbannav_cli/common/defaults.yaml")


@functools.lru_cache(maxsize=1)
def _schema() -> dict:
    """The packaged JSON schema (read through importlib.resources, so it works from a wheel)."""
    text = resources.files("urbannav_cli").joinpath("common/config.schema.yaml").read_text()
    return parse_yaml(text, "urbannav_cli/common/config.schema.yaml")


def _error_key(err) -> str:
    """Dotted key of a jsonschema error; for an unknown key, the unknown key itself."""
    path = [str(p) for p in err.absolute_path]
    if err.validator == "additionalProperties":
        extra = sorted(set(err.instance) - set(err.schema.get("properties", {})))
        if extra:
            return ".".join(path + [extra[0]])
    return ".".join(path) or "<top>"


def validate(cfg: dict, source: str = "config") -> None:
    """Validate ``cfg`` against the schema, then :func:`check_cross_fields`; one-line error
    ``"<source>: <dotted.key>: <what is wrong>"`` for the first problem."""
    _refuse_first(_schema(), cfg, source)
    check_cross_fields(cfg, source)


def validate_sections(cfg: dict, sections: tuple[str, ...], source: str = "config") -> None:
    """Validate only the ``sections`` of ``cfg`` against their part of the schema, with :func:`validate`'s
    one-line error: for code handed a config dict that need not have come through :func:`load_config`
    (``env_spec`` checks the ``env`` and ``reward`` sections it reads)."""
    schema = _schema()
    part = {"type": "object", "properties": {s: schema["properties"][s] for s in sections},
            "definitions": schema["definitions"]}
    _refuse_first(part, {s: cfg[s] for s in sections}, source)


def _refuse_first(schema: dict, instance: dict, source: str) -> None:
    """Fail with the first error (in key order) of ``instance`` against ``schema``, if any."""
    import jsonschema

    errors = sorted(jsonschema.Draft202012Validator(schema).iter_errors(instance),
                    key=lambda e: [str(p) for p in e.absolute_path])
    if errors:
        err = errors[0]
        key = _error_key(err)
        if err.validator == "additionalProperties":
            fail(f"{source}: {key}: unknown key (check the spelling against urbannav_cli/common/defaults.yaml)")
        fail(f"{source}: {key}: {err.message}")


def check_cross_fields(cfg: dict, source: str = "config") -> None:
    """Rules across keys (run by :func:`validate` after the schema).

    - ``snapshots.train`` and ``snapshots.test`` are non-empty half-open ranges ``[a, b)`` inside
      ``[0, snapshots.count)`` that do not overlap;
    - ``agents.ppo.num_envs`` is a multiple of ``agents.ppo.num_minibatches`` (every minibatch
      holds the same number of whole env sequences);
    - ``agents.gtrxl.attention_dim`` is a multiple of ``agents.gtrxl.attention_num_heads``;
    - every ``agents.variants`` entry's ``set``, merged into ``agents``, is a valid ``agents`` section;
    - ``env.airspace`` (:func:`check_airspace`), and each N of ``evaluate.airspace.n_uavs_list`` as
      its ``n_uavs``.
    """
    snaps = cfg["snapshots"]
    count = int(snaps["count"])
    for name in ("train", "test"):
        lo, hi = snaps[name]
        if not lo < hi:
            fail(f"{source}: snapshots.{name}: [{lo}, {hi}) is empty (need start < end)")
        if hi > count:
            fail(f"{source}: snapshots.{name}: [{lo}, {hi}) runs past snapshots.count = {count}")
    (a, b), (c, d) = snaps["train"], snaps["test"]
    if a < d and c < b:
        fail(f"{source}: snapshots.test: [{c}, {d}) overlaps snapshots.train [{a}, {b})")
    ppo = cfg["agents"]["ppo"]
    if ppo["num_envs"] % ppo["num_minibatches"]:
        fail(f"{source}: agents.ppo.num_envs: {ppo['num_envs']} is not divisible by "
             f"agents.ppo.num_minibatches = {ppo['num_minibatches']}")
    gtrxl = cfg["agents"]["gtrxl"]
    if gtrxl["attention_dim"] % gtrxl["attention_num_heads"]:
        fail(f"{source}: agents.gtrxl.attention_num_heads: {gtrxl['attention_num_heads']} does not divide "
             f"agents.gtrxl.attention_dim = {gtrxl['attention_dim']}")
    check_airspace(cfg["env"], source)
    for n in cfg["evaluate"].get("airspace", {}).get("n_uavs_list", []):  # each set's airspaces must fit too
        try:
            check_airspace({**cfg["env"], "airspace": {**cfg["env"]["airspace"], "n_uavs": n, "neighbours": 0}},
                           source)
        except UrbannavError as exc:
            fail(f"{source}: evaluate.airspace.n_uavs_list: N = {n}: {str(exc).split(': ', 1)[-1]}")
    from .variants import check_variants  # here: variants imports this module

    try:
        check_variants(cfg)
    except UrbannavError as exc:
        fail(f"{source}: {exc}")


# Starts are drawn at least env.airspace.separation s apart: spheres of diameter s around them are
# disjoint and lie in the start box widened by s/2 on every side. A config is refused unless the N
# spheres fill at most this fraction of that box (random sequential addition jams near 0.38 in 3D),
# so the draws (env.airspace.START_DRAWS per UAV) find room; the buildings are not counted.
START_PACKING_MAX = 0.2


def check_airspace(env: dict, source: str = "config") -> None:
    """The ``env.airspace`` rules the schema cannot state: ``neighbours`` ≤ ``n_uavs`` − 1, and ``n_uavs``
    starts ``separation`` apart fit the start box (:data:`START_PACKING_MAX`)."""
    air = env["airspace"]
    n, sep, k = int(air["n_uavs"]), float(air["separation"]), int(air["neighbours"])
    if k > n - 1:
        fail(f"{source}: env.airspace.neighbours: {k} is more than the {n - 1} other UAVs of an airspace of "
             f"env.airspace.n_uavs = {n}")
    sides = [float(hi) - float(lo) + sep for lo, hi in env["start_box"]]
    room = START_PACKING_MAX * sides[0] * sides[1] * sides[2]
    most = int(room / (math.pi / 6.0 * sep ** 3))
    if n > max(most, 1):
        fail(f"{source}: env.airspace.n_uavs: {n} UAVs cannot start env.airspace.separation = {sep:g} apart in "
             f"env.start_box (at most {max(most, 1)}: their spheres may fill {START_PACKING_MAX:g} of the box)")


def check_snapshot_count(cfg: dict, available: int, source: str) -> None:
    """Refuse data whose snapshot count disagrees with ``snapshots.count``.

    Call it wherever a stage learns how many snapshots the data holds (``available``, e.g. the
    length of the index's time axis); ``source`` names that file in the one-line error.
    """
    count = int(cfg["snapshots"]["count"])
    if int(available) != count:
        fail(f"{source}: holds {int(available)} snapshots but the config's snapshots.count is {count}")


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict:
    """Defaults ← profile YAML at ``path`` ← ``overrides``; validated. ``path=None`` gives defaults."""
    cfg = defaults()
    source = "defaults"
    if path is not None:
        path = Path(path)
        cfg = deep_merge(cfg, read_yaml(path))
        source = str(path)
    if overrides:
        cfg = deep_merge(cfg, overrides)
    validate(cfg, source)
    return cfg


# Keys added after results were made, each with the value that reproduces the behaviour from before
# it existed. A rerun key (the workflow's `settings` parameters) leaves such a key out while it holds
# that value, so a profile that pins it there (config/study-thrust0.yaml) reruns none of the runs made
# before the key existed, and any other value (the default thrust_init is 0.5) reruns what reads it.
# A mapping as the neutral value is matched by its entries: env.airspace is neutral whenever it flies
# one UAV with no neighbour observation, whatever its separation and conflict keys (they act on none).
# The HASH_NEUTRAL_KEYS among them leave every number of the env as it was: section_hash leaves them
# out too, so the policies, plans and evaluations made before such a key existed keep their hashes.
# evaluate.airspace (the evaluation against N) is read by `urbannav evaluate-airspace` and
# `zermelo --airspace` only: at its defaults it leaves the evaluate hash of every other stage as it was.
HASH_NEUTRAL_KEYS: dict[tuple[str, ...], Any] = {("env", "airspace"): {"n_uavs": 1, "neighbours": 0},
                                                 ("evaluate", "airspace"): {"n_uavs_list": [1, 2, 4, 8],
                                                                            "n_airspaces": 100}}
NEUTRAL_NEW_KEYS: dict[tuple[str, ...], Any] = {("agents", "ppo", "thrust_init"): 0.0, **HASH_NEUTRAL_KEYS}


def _is_neutral(value, neutral) -> bool:
    if isinstance(neutral, dict):
        return isinstance(value, dict) and all(value.get(k) == v for k, v in neutral.items())
    return value == neutral


def without_neutral_new_keys(tree: dict, prefix: tuple[str, ...] = (), keys: dict | None = None) -> dict:
    """A copy of the config subtree ``tree`` (found at key path ``prefix``) without the ``keys``
    (default :data:`NEUTRAL_NEW_KEYS`) that hold their neutral value."""
    keys = NEUTRAL_NEW_KEYS if keys is None else keys
    out = {}
    for key, value in tree.items():
        path = prefix + (key,)
        if path in keys and _is_neutral(value, keys[path]):
            continue
        out[key] = without_neutral_new_keys(value, path, keys) if isinstance(value, dict) else value
    return out


FLOW_ENV_SECTIONS = ("domain", "snapshots", "flow", "env", "reward")  # what a stage flying UAVs in the flow reads


def section_hash(cfg: dict, *sections: str) -> str:
    """A short stable sha256 of the given config sections (used to tie checkpoints to env configs),
    without the :data:`HASH_NEUTRAL_KEYS` that hold their neutral value."""
    payload = json.dumps({s: without_neutral_new_keys(cfg[s], (s,), HASH_NEUTRAL_KEYS)
                          if isinstance(cfg.get(s), dict) else cfg.get(s) for s in sections},
                         sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
