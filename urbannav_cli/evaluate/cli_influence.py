"""``urbannav influence``: does the wind matter? The flow-influence diagnostic of
:mod:`urbannav_cli.evaluate.influence` on the evaluation pairs of the test split.

Writes OUT/influence.json (summary: fractions with Wilson 95 % intervals, velocity change over Δt)
and OUT/outcomes.csv (one row per pair: the outcome of each method in each flow variant).

With ``--run RUN_DIR`` it flies that one trained agent only and writes its record to the JSON file
OUT, which a later run merges with ``--record OUT``: the pipeline flies each agent in a job of its own
(``influence_agent``), so a study's diagnostic is resumable run by run.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Optional

import typer

from ..common.atomic import atomic_dir, atomic_file
from ..common.config import load_config
from ..common.errors import fail
from ..common.manifest import write_record
from ..common.progress import summary
from ..env.episodes import make_flow
from . import INFLUENCE_DENSE_COPIES
from .influence import agent_record, diagnose, find_runs, run_checkpoint
from .protocol import evaluation_pairs

OUTPUTS = ("influence.json", "outcomes.csv")


def write_outcomes(path: Path, columns: dict) -> None:
    """CSV: ``pair_id`` then one outcome-name column per (method, flow variant)."""
    names = list(columns)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        for i in range(len(columns["pair_id"])):
            writer.writerow([columns[c][i] for c in names])


def read_records(paths: list[Path]) -> list[tuple[str, dict]]:
    """(file, record) of each per-agent record file; one-line error naming the file when it is missing
    or not a JSON object."""
    records = []
    for path in paths:
        try:
            record = json.loads(path.read_text())
        except FileNotFoundError:
            fail(f"{path}: per-agent influence record not found (urbannav influence --run writes it)")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            fail(f"{path}: not a readable JSON file ({type(exc).__name__})")
        if not isinstance(record, dict):
            fail(f"{path}: not a per-agent influence record (a JSON object)")
        records.append((str(path), record))
    return records


def command(
    config: Path = typer.Option(..., "--config", help="Profile YAML (config/*.yaml)."),
    index: Optional[Path] = typer.Option(None, "--index", help="Flow index directory, whose test split is flown "
                                                               "(default: the analytic flow)."),
    out: Path = typer.Option(..., "--out", help="Output directory (influence.json, outcomes.csv); with --run, "
                                                "the record's JSON file."),
    train: Optional[Path] = typer.Option(None, "--train", help="Training directory: every <run>/checkpoint.pt "
                                                               "in it is compared (omit: straight line only)."),
    run: Optional[Path] = typer.Option(None, "--run", help="One run directory (<run>/checkpoint.pt): fly only "
                                                           "this agent and write its record to the file --out."),
    record: Optional[list[Path]] = typer.Option(None, "--record", help="A per-agent record (a --run output) to "
                                                                       "merge into influence.json; repeatable."),
) -> None:
    """Fly the straight line (and every trained agent in --train) on the cfg.evaluate pairs in the real
    test-split flow, its time-mean field, a uniform wind and still air; write how often outcomes change."""
    cfg = load_config(config)
    if index is not None and not index.exists():
        fail(f"{index}: flow index not found")
    if run is not None and (train is not None or record):
        fail("influence: --run flies one agent; it takes neither --train nor --record")
    if run is not None:
        return one_agent(cfg, config, index, run, out)
    runs = find_runs(train) if train is not None else []
    records = read_records(record or [])
    tic = time.perf_counter()
    pairs = evaluation_pairs(cfg)
    flow = make_flow(cfg, index, split="test", copies=INFLUENCE_DENSE_COPIES)
    result, columns = diagnose(cfg, flow, pairs, runs, log=lambda line: typer.echo(f"influence: {line}"),
                               index_dir=index, records=records)
    with atomic_dir(out) as tmp:
        (tmp / "influence.json").write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
        write_outcomes(tmp / "outcomes.csv", columns)
    write_record(cfg, "influence", params={"n_pairs": result["n_pairs"], "seed": result["seed"],
                                           "uniform_wind": result["uniform_wind"], "runs": sorted(result["agents"])},
                 inputs=[p for p in (config, index) if p is not None] + [c for _, c in runs]
                 + [Path(where) for where, _ in records],
                 outputs=[out / name for name in OUTPUTS])
    s = result["straight"]
    summary("influence", f"straight line, changed outcomes vs the real flow: still air "
                         f"{100 * s['still']['changed']['fraction']:.1f}%, uniform "
                         f"{100 * s['uniform']['changed']['fraction']:.1f}%, time-mean "
                         f"{100 * s['time_mean']['changed']['fraction']:.1f}% of {result['n_pairs']} pairs; "
                         f"{len(result['agents'])} agents, {time.perf_counter() - tic:.1f} s → {out}")


def one_agent(cfg: dict, config: Path, index: Optional[Path], run_dir: Path, out: Path) -> None:
    """``--run``: the record of one trained agent (:func:`~urbannav_cli.evaluate.influence.agent_record`)."""
    from ..agents.policy import load_policy  # torch only when an agent is flown

    checkpoint = run_checkpoint(run_dir)
    if out.suffix != ".json":
        fail(f"{out}: with --run the output is the record's JSON file (*.json)")
    tic = time.perf_counter()
    policy = load_policy(checkpoint, cfg, index)
    pairs = evaluation_pairs(cfg)
    flow = make_flow(cfg, index, split="test", copies=INFLUENCE_DENSE_COPIES)
    record = agent_record(cfg, flow, pairs, run_dir.name, checkpoint, policy,
                          log=lambda line: typer.echo(f"influence: {line}"))
    with atomic_file(out) as tmp:
        tmp.write_text(json.dumps(record, sort_keys=True) + "\n")
    variant, _, seed = run_dir.name.rpartition("_s")
    stage = f"influence-{variant}-s{seed}" if variant else f"influence-{run_dir.name}"
    write_record(cfg, stage, params={"n_pairs": record["n_pairs"], "seed": record["seed"],
                                     "agent_flows": record["agent_flows"]},
                 inputs=[p for p in (config, index) if p is not None] + [checkpoint], outputs=[out])
    changed = {name: v["changed"]["fraction"] for name, v in record["result"].items()
               if isinstance(v, dict) and "changed" in v}
    summary("influence", f"{run_dir.name}: success {100 * record['result']['real']['success']['fraction']:.1f}% in "
                         f"the real flow; changed outcomes "
                         + ", ".join(f"{name} {100 * f:.1f}%" for name, f in changed.items())
                         + f" of {record['n_pairs']} pairs; {time.perf_counter() - tic:.1f} s → {out}")
