"""``urbannav report``: Table 1, learning curves, trajectory pictures, metrics.json, report.md/html."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from ..common.atomic import atomic_dir
from ..common.config import FLOW_ENV_SECTIONS, load_config, section_hash
from ..common.errors import fail
from ..common.manifest import verify_inputs, write_record
from ..common.progress import summary
from . import airspace as airspace_report
from . import document, figures
from . import influence as influence_section
from . import study
from . import zermelo as zermelo_report
from .metrics import (benchmark_files, display_names, evaluation_metrics, finished_training_logs, learning_curves,
                      learning_logs, progress_logs, read_eval_tables, stage_peak_rss, stage_times,
                      training_speed)

FAILURE_MAP_METHODS = ("flow-gtrxl", "gtrxl", "lstm", "mlp", "zermelo", "straight")


def zero_shot_tables(results: Path, cfg: dict) -> dict:
    """``{condition: {method: {seed: columns}}}`` from ``results/zeroshot/<condition>/*.csv``."""
    root = results / "zeroshot"
    conditions = sorted(p.name for p in root.iterdir() if p.is_dir() and any(p.glob("*.csv"))) if root.is_dir() else []
    return {c: read_eval_tables(results, cfg, f"zeroshot/{c}")[1] for c in conditions}


PAIRED = ("flow-gtrxl", "flow-gtrxl-zeroflow")  # the key comparison: the flow-aware agent and its flow-zeroed twin
PAIRED_FIGURE = "trajectories_flow_vs_zeroed.png"


def paired_trajectory_parts(cfg: dict, results: Path, out: Path, labels: dict) -> list[tuple]:
    """The report section of :func:`figures.plot_paired_trajectories` for :data:`PAIRED` (seed 0 of
    each), written into ``out``; [] unless both have trajectories with wind speeds."""
    paths = {m: results / "eval" / f"{m}_s0_trajectories.npz" for m in PAIRED}
    if not all(p.is_file() for p in paths.values()):
        return []
    with np.load(paths[PAIRED[0]]) as first, np.load(paths[PAIRED[1]]) as second:
        if "wind_speed" not in first.files or "wind_speed" not in second.files:
            return []
    stats = figures.plot_paired_trajectories(paths, cfg["domain"], out / PAIRED_FIGURE, labels)
    a, b = (stats[m] for m in PAIRED)
    return [("heading", "Where the flow-aware agent and its flow-zeroed twin fly differently"),
            ("para", f"The first {cfg['evaluate']['n_trajectories']} test pairs, seed 0 of each, every flight coloured "
                     f"by the wind speed the UAV met. Over these flights: mean height {a['mean_height']:.2f} h against "
                     f"{b['mean_height']:.2f} h, mean wind speed met {a['mean_wind_speed']:.2f} against "
                     f"{b['mean_wind_speed']:.2f} U∞ (a handful of flights: a picture, not a statistic)."),
            ("image", PAIRED_FIGURE)]


def build_report(cfg: dict, results: Path, out: Path, bench_dir: Path | None = None) -> dict:
    """Write the report files into ``out`` (an existing directory); returns the metrics dict. A
    shared-airspace profile gets its own report (:func:`urbannav_cli.report.airspace.build_airspace_report`)."""
    if airspace_report.shared_airspace(cfg):
        return airspace_report.build_airspace_report(cfg, results, out)
    window = int(cfg["report"]["moving_average"])
    labels = display_names(cfg)
    evaluation = evaluation_metrics(results, cfg)
    _, tables = read_eval_tables(results, cfg)
    curves = learning_curves(learning_logs(results), window)
    times = stage_times(bench_dir)
    rss = stage_peak_rss(bench_dir)
    speed = training_speed(results)
    made = {}
    if curves:
        figures.plot_learning_curves(curves, out / "learning_curves.png", window, labels)
        made["learning_curves"] = "learning_curves.png"
    mapped = [m for m in FAILURE_MAP_METHODS if m in tables]
    if mapped and "start_x" in next(iter(tables[mapped[0]].values())):
        figures.plot_failure_maps(tables, cfg["domain"], out / "failure_maps.png", labels, mapped)
        made["failure_maps"] = "failure_maps.png"
    statistics = study.study_statistics(cfg, tables, evaluation, zero_shot_tables(results, cfg))
    for method, m in evaluation["methods"].items():
        for _seed, table in sorted(m["tables"].items()):
            npz = Path(table).with_name(Path(table).stem + "_trajectories.npz")
            if npz.is_file():  # one picture per method: its first seed's table
                name = f"trajectories_{method}.png"
                figures.plot_trajectories(npz, cfg["domain"], out / name, m["display"])
                made[f"trajectories_{method}"] = name
                break
    zermelo = zermelo_report.zermelo_metrics(results, evaluation, cfg)
    parts = zermelo_report.insert_after_findings(document.sections(cfg, evaluation, statistics["rates"], times, made,
                                                                   window, rss, speed),
                                                 study.study_parts(statistics, labels, cfg, made)
                                                 + zermelo_report.zermelo_parts(zermelo))
    parts, influence, influence_figure = influence_section.add_section(parts, results, out, labels)
    if influence_figure:
        made["influence"] = influence_figure
    paired = paired_trajectory_parts(cfg, results, out, labels)
    if paired:
        parts += paired
        made["paired_trajectories"] = PAIRED_FIGURE
    (out / "report.md").write_text(document.render_markdown(parts))
    (out / "report.html").write_text(document.render_html(parts))
    metrics = {"profile": cfg.get("profile"), "n_pairs": cfg["evaluate"]["n_pairs"],
               "evaluate_seed": cfg["evaluate"]["seed"], **evaluation,
               "findings": document.findings(evaluation, statistics["rates"]),
               "zermelo": zermelo, "study": statistics,
               "stage_seconds": times, "stage_max_rss_mb": rss, "training_speed": speed, "figures": sorted(made.values()),
               "constants": {s: cfg.get(s) for s in ("env", "reward", "zermelo")}}
    if influence is not None:
        metrics["influence"] = influence
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True, default=float) + "\n")
    return metrics


def command(
    config: Path = typer.Option(..., "--config", help="Profile YAML (config/*.yaml)."),
    results: Path = typer.Option(..., "--results", help="Results directory with eval/ and train/."),
    out: Path = typer.Option(..., "--out", help="Report directory (may be RESULTS itself)."),
    bench_dir: Optional[Path] = typer.Option(None, "--bench-dir", help="Snakemake benchmark files (*.tsv)."),
) -> None:
    """Write OUT/report.md, report.html, metrics.json, learning_curves.png and trajectories_<method>.png."""
    cfg = load_config(config)
    if not results.is_dir():
        fail(f"{results}: results directory not found")
    tic = time.perf_counter()
    zero_shot_dirs = sorted(p for p in (results / "zeroshot").glob("*") if p.is_dir())
    if airspace_report.shared_airspace(cfg):
        zero_shot_dirs.append(results / "airspace")
    verify_inputs(cfg, [results / "eval", *zero_shot_dirs, *finished_training_logs(results), *progress_logs(results)])
    out.mkdir(parents=True, exist_ok=True)
    staging = out / ".report-staging"
    with atomic_dir(staging) as tmp:  # build everything aside, then move the files in
        metrics = build_report(cfg, results, tmp, bench_dir)
        written = sorted(p.name for p in tmp.iterdir())
        for name in written:
            shutil.move(str(tmp / name), str(out / name))
    shutil.rmtree(staging, ignore_errors=True)
    inputs = [results / "eval", *zero_shot_dirs, *finished_training_logs(results), *progress_logs(results),
              results / influence_section.RELATIVE_PATH]  # the config: params "settings"
    write_record(cfg, "report", params={"window": int(cfg["report"]["moving_average"]),
                                        "methods": list(metrics["methods"]),
                                        "settings": section_hash(cfg, *FLOW_ENV_SECTIONS, "zermelo", "evaluate",
                                                                 "agents", "report")},
                 inputs=[p for p in inputs if p.exists()] + benchmark_files(bench_dir),
                 outputs=[out / name for name in written])
    summary("report", f"{len(metrics['methods'])} methods, {len(written)} files, "
                      f"{time.perf_counter() - tic:.1f} s → {out}")
