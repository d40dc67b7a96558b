"""Read the evaluation tables, training logs and stage benchmarks; compute Table 1 and its metrics.

- ``RESULTS/eval/<method>.csv`` or ``<method>_s<seed>.csv``: per-episode tables of ``urbannav evaluate``.
- ``RESULTS/train/<variant>_s<seed>/episodes.csv``: per-episode training log (learning curves).
- ``BENCH_DIR/*.tsv``: Snakemake benchmark files (first column ``s``: wall seconds of the rule).
"""

from __future__ import annotations

import csv
import zipfile
import re
from pathlib import Path

import numpy as np

from ..common.config import defaults
from ..common.errors import fail
from ..common.variants import variant_label, variant_names
from ..common.vocabulary import RATE_COLUMNS

BASELINE_DISPLAY = {"zermelo": "Zermelo", "zermelo-start": "Zermelo, planned in the start snapshot",
                    "zermelo-clairvoyant": "Zermelo, clairvoyant", "zermelo-mpc": "Zermelo, receding horizon",
                    "straight": "Straight line"}


def display_names(cfg: dict | None = None) -> dict[str, str]:
    """Method → display name, in report order: the baselines, then the registered variants
    (``agents.variants`` labels) in reverse registration order (flow-aware first for the defaults)."""
    cfg = defaults() if cfg is None else cfg
    return {**BASELINE_DISPLAY, **{v: variant_label(cfg, v) for v in reversed(variant_names(cfg))}}


DISPLAY = display_names()  # the packaged defaults' names (a profile's own: display_names(cfg))
METHOD_ORDER = tuple(DISPLAY)
# Table 1 of Tonti & Vinuesa 2025: success and crash rates (%) on 1000 start-goal pairs; the paper's
# The paper's Table 1. Its Zermelo "crash" is every failure (success + crash = 100): no crash-only figure
# (None); its agents' crash rates count crashes only, as ours do.
PAPER = {"zermelo": {"success": 61.3, "crash": None}, "flow-gtrxl": {"success": 97.6, "crash": 0.2},
         "gtrxl": {"success": 95.7, "crash": 0.4}, "lstm": {"success": 86.7, "crash": 0.5}}
METRICS = (*RATE_COLUMNS, "steps_to_target", "energy", "path_length", "normalised_return", "thrust", "action_change")
OPTIONAL_COLUMNS = ("thrust", "action_change")  # written by evaluate since the study; NaN for older tables
TABLE_NAME = re.compile(r"^(?P<method>[a-z][a-z0-9-]*?)(?:_s(?P<seed>\d+))?$")
EVAL_COLUMNS = ("outcome", *RATE_COLUMNS, "steps", "energy", "path_length", "return")


TEXT_COLUMNS = ("outcome",)  # required columns that hold words; every other required column is numeric
OWN_BENCHMARK = "report"  # the report stage's own Snakemake benchmark file, written after it finishes


def read_csv(path: Path, required: tuple[str, ...], delimiter: str = ",") -> dict[str, np.ndarray]:
    """Columns of a CSV file as arrays (numeric where possible); one-line error naming the file.

    A row whose field count differs from the header's, or a required numeric column holding a
    non-number, is an error naming the file, the line and the column.
    """
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f, delimiter=delimiter)
            rows = list(reader)
    except OSError as exc:
        fail(f"{path}: cannot read ({exc.strerror})")
    except (UnicodeDecodeError, csv.Error) as exc:
        fail(f"{path}: not a readable CSV table ({exc})")
    header = rows[0].keys() if rows else []
    missing = [c for c in required if c not in header]
    if not rows or missing:
        fail(f"{path}: {'no rows' if not rows else 'missing columns ' + ', '.join(missing)}")
    ncol = len(reader.fieldnames)
    for line, row in enumerate(rows, start=2):
        if None in row or None in row.values():
            got = ncol + len(row.get(None) or []) - sum(v is None for k, v in row.items() if k is not None)
            fail(f"{path}: line {line} has {got} fields, the header has {ncol} (corrupt or truncated row)")
    for col in required:
        if col in TEXT_COLUMNS:
            continue
        for line, row in enumerate(rows, start=2):
            try:
                float(row[col])
            except ValueError:
                fail(f"{path}: line {line}: column {col} = {row[col]!r} is not a number")
    out = {}
    for col in header:
        values = [r[col] for r in rows]
        try:
            out[col] = np.array(values, dtype=np.float64)
        except ValueError:
            out[col] = np.array(values)
    return out


def find_eval_tables(results: Path, names: dict | None = None,
                     directory: str = "eval") -> dict[str, dict[int | None, Path]]:
    """``{method: {seed or None: path}}`` from ``results/<directory>/*.csv``; ``names``: the known
    methods (:func:`display_names`; default the packaged defaults')."""
    names = DISPLAY if names is None else names
    tables: dict[str, dict] = {}
    for path in sorted((results / directory).glob("*.csv")):
        match = TABLE_NAME.match(path.stem)
        if not match or match.group("method") not in names:
            fail(f"{path}: not an evaluation table name (expected <method>.csv or <method>_s<seed>.csv, "
                 f"method one of {', '.join(names)})")
        seed = match.group("seed")
        tables.setdefault(match.group("method"), {})[None if seed is None else int(seed)] = path
    if not tables:
        fail(f"{results / directory}: no evaluation tables (*.csv)")
    return tables


def table_metrics(table: dict, r_min: float, r_max: float) -> dict:
    """Rates in %, mean steps of the successful episodes, mean energy and path length, mean normalised return."""
    success = table["success"].astype(bool)
    span = max(r_max - r_min, 1e-12)
    out = {c: 100.0 * float(np.mean(table[c])) for c in RATE_COLUMNS}
    out["steps_to_target"] = float(np.mean(table["steps"][success])) if success.any() else float("nan")
    out["energy"] = float(np.mean(table["energy"]))
    out["path_length"] = float(np.mean(table["path_length"]))
    out["normalised_return"] = float(np.mean((table["return"] - r_min) / span))
    for c in OPTIONAL_COLUMNS:  # mean over episodes with a value (action_change: NaN for a one-step episode)
        values = np.asarray(table[c], float) if c in table else np.array([np.nan])
        out[c] = float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")
    out["episodes"] = int(len(success))
    return out


def aggregate(per_seed: list[dict]) -> dict:
    """{metric: {"mean", "sd", "n_seeds"}} over seeds (sd = sample s.d., NaN with one seed)."""
    out = {}
    for m in METRICS:
        values = np.array([d[m] for d in per_seed], float)
        finite = values[np.isfinite(values)]
        out[m] = {"mean": float(finite.mean()) if finite.size else float("nan"),
                  "sd": float(finite.std(ddof=1)) if finite.size > 1 else float("nan"),
                  "n_seeds": int(len(values))}
    return out


def read_eval_tables(results: Path, cfg: dict | None = None, directory: str = "eval") -> tuple[dict, dict]:
    """(``{method: {seed: path}}``, ``{method: {seed: columns}}``) of ``results/<directory>``, methods in
    report order."""
    names = display_names(cfg)
    found = find_eval_tables(results, names, directory)
    order = list(names)
    found = {m: found[m] for m in sorted(found, key=order.index)}
    return found, {m: {s: read_csv(p, EVAL_COLUMNS) for s, p in seeds.items()} for m, seeds in found.items()}


def evaluation_metrics(results: Path, cfg: dict | None = None, directory: str = "eval",
                       return_range: tuple[float, float] | None = None) -> dict:
    """Per method: its tables, per-seed metrics and the aggregate; the return range used to normalise
    (``return_range``, else min/max over every episode read here)."""
    names = display_names(cfg)
    found, tables = read_eval_tables(results, cfg, directory)
    if return_range is None:
        returns = np.concatenate([t["return"] for seeds in tables.values() for t in seeds.values()])
        return_range = (float(returns.min()), float(returns.max()))
    r_min, r_max = return_range
    methods = {}
    for method in tables:
        per_seed = {s: table_metrics(t, r_min, r_max) for s, t in tables[method].items()}
        methods[method] = {"display": names[method], "tables": {str(s): str(found[method][s]) for s in per_seed},
                           "per_seed": {str(s): v for s, v in per_seed.items()},
                           "aggregate": aggregate(list(per_seed.values())), "paper": PAPER.get(method)}
    return {"methods": methods, "return_range": [r_min, r_max]}


def finished(run: Path) -> bool:
    """A training run folder whose run has finished: its final ``checkpoint.pt`` exists (a study is run
    over several sittings, and a run still training has only its periodic checkpoints)."""
    return (run / "checkpoint.pt").is_file()


def finished_run_files(results: Path, name: str) -> list[Path]:
    """``results/train/*/<name>`` of the runs that finished (:func:`finished`)."""
    return [p for p in sorted((results / "train").glob(f"*/{name}")) if finished(p.parent)]


def finished_training_logs(results: Path) -> list[Path]:
    """``results/train/*/episodes.csv`` of the runs that finished (:func:`finished`)."""
    return finished_run_files(results, "episodes.csv")


def learning_logs(results: Path) -> dict[str, dict[int, dict]]:
    """``{variant: {seed: episodes.csv columns}}`` from ``results/train/<variant>_s<seed>/``, finished
    runs only (:func:`finished`): a run still training would cut its variant's seed band to its length."""
    logs: dict[str, dict] = {}
    for run in sorted((results / "train").glob("*_s*")):
        match = TABLE_NAME.match(run.name)
        if not run.is_dir() or not match or match.group("seed") is None or not finished(run):
            continue
        path = run / "episodes.csv"
        if not path.is_file():
            fail(f"{path}: training episode log not found")
        logs.setdefault(match.group("method"), {})[int(match.group("seed"))] = read_csv(
            path, ("iteration", "global_step", "return", "success", "crash"))
    return logs


def training_speed(results: Path) -> dict[str, dict]:
    """Per finished training run (``results/train/<run>/progress.csv``): env steps, wall seconds,
    steps per second overall (env and update, the first iteration's cold start included) and from the
    second iteration on, and the block pool's mean hit rate (``flow_hit_rate``; ``None`` for a run on
    the dense split, which logs no such column)."""
    speed = {}
    for path in progress_logs(results):
        log = read_csv(path, ("iteration", "global_step", "wall_time"))
        steps, wall = log["global_step"], log["wall_time"]
        hit = log.get("flow_hit_rate")  # empty strings on the dense split
        hit = hit if hit is not None and hit.dtype.kind == "f" else None
        after_first = (float(steps[-1] - steps[0]) / float(wall[-1] - wall[0])) if len(steps) > 1 else None
        speed[path.parent.name] = {"steps": int(steps[-1]), "wall_s": float(wall[-1]),
                                   "sps_overall": float(steps[-1] / wall[-1]),
                                   "sps_after_first_iteration": after_first, "first_iteration_s": float(wall[0]),
                                   "pool_hit_rate": None if hit is None else float(np.mean(hit))}
    return speed


def progress_logs(results: Path) -> list[Path]:
    """``results/train/*/progress.csv`` of the finished runs (the training-speed table's inputs)."""
    return finished_run_files(results, "progress.csv")


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` samples; NaN until the first full window (the curves
    start at episode ``window``, not with a shorter, noisier average)."""
    c = np.cumsum(np.insert(np.asarray(values, float), 0, 0.0))
    n = np.arange(1, len(values) + 1)
    lo = np.maximum(n - window, 0)
    return np.where(n >= window, (c[n] - c[lo]) / np.maximum(n - lo, 1), np.nan)


def learning_curves(logs: dict, window: int = 200) -> dict:
    """Per variant and seed: iteration and the ``window``-episode moving averages of the normalised
    return (min/max over every variant's training episodes), success and crash, and conflict where the
    log has it (a shared airspace's episodes.csv)."""
    if not logs:
        return {}
    returns = np.concatenate([log["return"] for seeds in logs.values() for log in seeds.values()])
    r_min, r_max = float(returns.min()), float(returns.max())
    span = max(r_max - r_min, 1e-12)
    curves = {}
    for variant, seeds in logs.items():
        curves[variant] = {}
        for seed, log in seeds.items():
            curves[variant][seed] = {
                "iteration": log["iteration"], "global_step": log["global_step"],
                "return": moving_average((log["return"] - r_min) / span, window),
                "success": moving_average(log["success"], window),
                "crash": moving_average(log["crash"], window),
                **({"conflict": moving_average(log["conflict"], window)} if "conflict" in log else {}),
            }
    return curves


TRAJECTORY_ARRAYS = {"positions": 3, "start": 2, "target": 2, "outcome": 1, "slice_u": 2, "slice_z": 0, "grid_origin": 1,
                     "grid_spacing": 1}  # array name -> ndim, in <method>_trajectories.npz


def read_trajectories(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a ``<method>_trajectories.npz`` (see ``evaluate.runner``); one-line error when the
    file is corrupt or lacks an array."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        fail(f"{path}: corrupt or unreadable trajectories file ({type(exc).__name__}: {exc})")
    bad = [f"{k} (missing)" if k not in data else f"{k} ({data[k].ndim}-D, expected {nd}-D)"
           for k, nd in TRAJECTORY_ARRAYS.items() if k not in data or data[k].ndim != nd]
    if bad:
        fail(f"{path}: not an evaluation trajectories file: {', '.join(bad)}")
    return data


def benchmark_files(bench_dir: Path | None) -> list[Path]:
    """Snakemake benchmark files ``bench_dir/*.tsv`` of the stages before the report (its own excluded:
    Snakemake writes it after the report ran, so it is neither an input nor a stage time of this run)."""
    if bench_dir is None or not Path(bench_dir).is_dir():
        return []
    return [p for p in sorted(Path(bench_dir).glob("*.tsv")) if p.stem != OWN_BENCHMARK]


def stage_peak_rss(bench_dir: Path | None) -> dict[str, float]:
    """Peak resident memory (MB) per Snakemake rule: the ``max_rss`` column of ``bench_dir/*.tsv``,
    which Snakemake sums over the job's processes (all ranks of an MPI ``convert``). Rules whose file
    has no number there (a job too short to be sampled, or an older benchmark file) are left out."""
    peaks = {}
    for path in benchmark_files(bench_dir):
        rows = read_csv(path, ("s",), delimiter="\t")
        values = [float(v) for v in np.atleast_1d(rows.get("max_rss", [])) if _is_number(v)]
        if values:
            peaks[path.stem] = max(values)
    return peaks


def _is_number(value) -> bool:
    try:
        return np.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def stage_times(bench_dir: Path | None) -> dict[str, float]:
    """Wall seconds per Snakemake rule from ``bench_dir/*.tsv`` (empty when absent)."""
    times = {}
    for path in benchmark_files(bench_dir):
        rows = read_csv(path, ("s",), delimiter="\t")
        times[path.stem] = float(np.mean(rows["s"]))
    return times
