"""report: Table 1 numbers from the tables, mean ± s.d. over seeds, honest findings, figures, bad input."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.report.metrics import find_eval_tables, moving_average

from helpers import smoke_yaml, write_eval


def write_progress(path: Path, wall_times: list[float], hit_rates: list[float] | None = None) -> None:
    """A training progress log of 4096 env steps per iteration at ``wall_times`` (s since the start);
    ``hit_rates``: the block pool's, else the empty column of a run on the dense split."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "global_step", "wall_time", "sps", "flow_hit_rate"])
        for i, wall in enumerate(wall_times):
            w.writerow([i + 1, 4096 * (i + 1), wall, 0.0, "" if hit_rates is None else hit_rates[i]])


@pytest.fixture
def results(tmp_path):
    rng = np.random.default_rng(0)
    res = tmp_path / "results"
    (res / "eval").mkdir(parents=True)
    write_eval(res / "eval" / "zermelo.csv", np.arange(10) < 6, rng)
    write_eval(res / "eval" / "lstm_s0.csv", np.arange(10) < 4, rng)
    write_eval(res / "eval" / "lstm_s1.csv", np.arange(10) < 5, rng)
    run = res / "train" / "lstm_s0"
    run.mkdir(parents=True)
    with open(run / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "global_step", "return", "length", "outcome", "success", "crash", "out_of_bounds"])
        for i in range(300):
            s = i % 3 == 0
            w.writerow([i // 10, i * 20, 50.0 if s else -50.0, 20, 1 if s else 2, int(s), int(not s), 0])
    (run / "checkpoint.pt").write_bytes(b"")  # the final checkpoint marks a finished run (the report never reads it)
    write_progress(run / "progress.csv", [10.0, 12.0, 14.0], hit_rates=[0.9, 0.95, 1.0])
    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "zermelo.tsv").write_text("s\th:m:s\tmax_rss\n12.5\t0:00:12\t100\n")
    return res, bench


def test_report_numbers_and_findings(tmp_path, results):
    res, bench = results
    cfg = smoke_yaml(tmp_path)
    result = CliRunner().invoke(app, ["report", "--config", str(cfg), "--results", str(res), "--out", str(res),
                                      "--bench-dir", str(bench)])
    assert result.exit_code == 0, result.output
    metrics = json.loads((res / "metrics.json").read_text())
    lstm = metrics["methods"]["lstm"]["aggregate"]["success"]
    assert lstm["mean"] == pytest.approx(45.0) and lstm["sd"] == pytest.approx(np.std([40, 50], ddof=1))
    assert metrics["methods"]["zermelo"]["aggregate"]["success"]["mean"] == pytest.approx(60.0)
    assert metrics["stage_seconds"] == {"zermelo": 12.5}
    assert metrics["stage_max_rss_mb"] == {"zermelo": 100.0}  # Snakemake's max_rss beside the wall time
    md = (res / "report.md").read_text()
    assert "| zermelo | 12.5 | 100 |" in md
    # the total is the listed jobs', and the text says that the table covers only this checkout's jobs
    assert "| total of the listed jobs | 12.5 | 100 (largest) |" in md
    assert "lists only the jobs that ran in this checkout" in md and "wall time of every finished training run (1)" in md
    # 3 x 4096 steps in 14 s overall, 2 x 4096 in the 4 s after the first iteration, mean hit rate 0.95
    assert "| lstm_s0 | 12,288 | 14.0 | 10.0 | 878 | 2048 | 0.9500 |" in md
    assert "61.3" in md and "86.7" in md  # the paper's numbers beside ours
    assert "45.0 ± 7.1" in md
    # 40 and 50 % over two seeds (the t interval over seeds and pairs: two seeds leave about one degree of
    # freedom, so it is wide) against 6/10 (Wilson [31.3, 83.2]): the intervals overlap, no ordering is claimed
    assert "PPO+LSTM (45.0% [8.2, 81.8]) against open-loop Zermelo (60.0% [31.3, 83.2]): not resolved" in md
    assert ("By mean success the paper's methods order Zermelo > PPO+LSTM; the paper's order is "
            "PPO+LSTM > Zermelo. Judged from the 95% intervals, the paper's claims read: PPO+LSTM above "
            "Zermelo: not resolved at this sample size.") in md
    assert "DIFFERS" not in md and "does NOT beat" not in md
    assert (res / "report.html").read_text().startswith("<!DOCTYPE html>")
    assert (res / "learning_curves.png").stat().st_size > 10_000
    record = json.loads((tmp_path / "manifest" / "smoke" / "report.json").read_text())
    assert not any(f["path"].endswith(".yaml") for f in record["inputs"])  # the config enters as its hash
    assert len(record["params"]["settings"]) == 16


def test_findings_order_methods_only_where_their_intervals_are_apart():
    from urbannav_cli.report.document import relation

    def summary(lo, hi, seeds=3):
        return {"mean": (lo + hi) / 2, "ci95": [lo, hi], "n_seeds": seeds, "worst": {"seed": 0, "value": lo}}

    baseline = {"mean": 50.0, "ci95": [45.0, 55.0], "n_seeds": 1, "worst": {"seed": None, "value": 50.0}}
    assert relation(summary(60, 70), baseline) == "above"
    assert relation(summary(30, 40), baseline) == "below"
    assert relation(summary(52, 70), baseline) == "not resolved at this sample size"
    assert relation(summary(90, 95, seeds=1), baseline) == "not resolved (one training seed)"
    from urbannav_cli.report.document import findings

    means = {"path_length": {"mean": 4.0}, "thrust": {"mean": 1.0}}
    evaluation = {"methods": {m: {"display": m.upper(), "aggregate": means} for m in ("straight", "lstm", "mlp", "gtrxl")}}
    rates = {"straight": {"success": baseline}, "lstm": {"success": summary(90, 95, seeds=1)},
             "mlp": {"success": summary(60, 70)}, "gtrxl": {"success": summary(52, 70)}}
    line = next(t for t in findings(evaluation, rates) if t.startswith("The straight-line baseline"))
    assert "above it (intervals apart): MLP." in line  # why each of the others is not ordered is said
    assert line.endswith("Not resolved against it: LSTM (one training seed); GTRXL.")


def test_trajectory_picture_from_evaluate_output(tmp_path):
    cfg = smoke_yaml(tmp_path, evaluate={"n_pairs": 3, "n_trajectories": 3})
    res = tmp_path / "results"
    runner = CliRunner()
    result = runner.invoke(app, ["evaluate", "--config", str(cfg), "--method", "straight",
                                 "--out", str(res / "eval" / "straight.csv")])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["report", "--config", str(cfg), "--results", str(res), "--out", str(tmp_path / "rep")])
    assert result.exit_code == 0, result.output
    png = tmp_path / "rep" / "trajectories_straight.png"
    assert png.stat().st_size > 20_000
    assert not (tmp_path / "rep" / "learning_curves.png").exists()  # no training logs → no curves


def test_runs_still_training_are_left_out_of_the_learning_curves(results):
    """A study is run over several sittings: a run without its final checkpoint.pt is still training, and
    its short log must not enter the curves (it would cut its variant's seed band to its length)."""
    from urbannav_cli.report.metrics import finished_training_logs, learning_logs

    res, _ = results
    running = res / "train" / "lstm_s1"
    running.mkdir()
    shutil.copy(res / "train" / "lstm_s0" / "episodes.csv", running / "episodes.csv")
    assert list(learning_logs(res)["lstm"]) == [0]
    assert finished_training_logs(res) == [res / "train" / "lstm_s0" / "episodes.csv"]
    (running / "checkpoint.pt").write_bytes(b"")
    assert list(learning_logs(res)["lstm"]) == [0, 1]


def test_training_speed_counts_the_cold_start_and_tells_pool_runs_from_dense_ones(results):
    from urbannav_cli.report.metrics import training_speed

    res, _ = results
    dense = res / "train" / "gtrxl_s0"
    dense.mkdir()
    write_progress(dense / "progress.csv", [4.0, 6.0])
    (dense / "checkpoint.pt").write_bytes(b"")
    running = res / "train" / "gtrxl_s1"  # no final checkpoint: still training, left out
    running.mkdir()
    write_progress(running / "progress.csv", [1.0])
    speed = training_speed(res)
    assert sorted(speed) == ["gtrxl_s0", "lstm_s0"]
    assert speed["lstm_s0"]["sps_overall"] == pytest.approx(3 * 4096 / 14.0)
    assert speed["lstm_s0"]["sps_after_first_iteration"] == pytest.approx(2 * 4096 / 4.0)
    assert speed["lstm_s0"]["first_iteration_s"] == 10.0 and speed["lstm_s0"]["pool_hit_rate"] == pytest.approx(0.95)
    assert speed["gtrxl_s0"]["pool_hit_rate"] is None and speed["gtrxl_s0"]["steps"] == 8192


def test_moving_average_is_exact():
    x = np.random.default_rng(1).normal(size=500)
    ma = moving_average(x, 200)
    np.testing.assert_allclose(ma[199:], np.convolve(x, np.ones(200) / 200, mode="valid"))
    assert np.isnan(ma[:199]).all()  # the curves start at a full window


def test_bad_inputs(tmp_path, results):
    res, _ = results
    cfg = smoke_yaml(tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["report", "--config", str(cfg), "--results", str(tmp_path / "none"),
                                 "--out", str(tmp_path / "o")])
    assert isinstance(result.exception, UrbannavError) and "none: results directory not found" in str(result.exception)
    (res / "eval" / "weird name.csv").write_text("x\n1\n")
    with pytest.raises(UrbannavError, match="weird name.csv: not an evaluation table name"):
        find_eval_tables(res)
    (res / "eval" / "weird name.csv").unlink()
    (res / "eval" / "straight.csv").write_text("pair_id,outcome\n0,success\n")
    out = tmp_path / "o"
    result = runner.invoke(app, ["report", "--config", str(cfg), "--results", str(res), "--out", str(out)])
    assert isinstance(result.exception, UrbannavError)
    assert "straight.csv: missing columns" in str(result.exception)
    assert not (out / "report.md").exists()


def test_table1_sets_failure_beside_failure_and_crash_beside_crash():
    """The paper's Zermelo crash rate is all its failures (61.3 + 38.7 = 100), its agents' are crashes only:
    Table 1 compares each with the same quantity of ours, and gives the paper no crash-only Zermelo figure."""
    from urbannav_cli.report.document import table1

    def stat(x):
        return {"mean": x, "sd": float("nan"), "n_seeds": 1}

    keys = ("crash", "out_of_bounds", "timeout", "steps_to_target", "energy", "path_length", "normalised_return",
            "thrust")
    methods = {m: {"display": m, "aggregate": {"success": stat(s), **{k: stat(1.0) for k in keys}}}
               for m, s in (("zermelo", 86.2), ("flow-gtrxl", 99.8))}
    header, rows = table1({"methods": methods})
    cols = {name: i for i, name in enumerate(header)}
    zermelo, flow = rows
    assert zermelo[cols["Failure % (paper)¹"]] == "38.7" and zermelo[cols["Crash % (paper)¹"]] == "–"
    assert zermelo[cols["Failure % (ours)¹"]] == "13.8"
    assert flow[cols["Failure % (paper)¹"]] == "2.4" and flow[cols["Crash % (paper)¹"]] == "0.2"


def test_paired_trajectories_colour_by_the_wind_and_report_height(tmp_path):
    """Two methods' saved flights over the same pairs: the figure is drawn and the stated mean height and
    wind speed are those of the saved flight points; files without wind speeds are refused."""
    from urbannav_cli.common.config import load_config
    from urbannav_cli.report.figures import plot_paired_trajectories

    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "smoke.yaml")
    rng = np.random.default_rng(0)
    paths = {}
    for m, height in (("flow-gtrxl", 0.4), ("flow-gtrxl-zeroflow", 1.2)):
        pos = np.full((2, 6, 3), np.nan)
        pos[:, :4] = np.stack([np.linspace(-1, 3, 4), np.full(4, height), np.zeros(4)], axis=1)
        wind = np.where(np.isfinite(pos[..., 0]), 0.5 if height < 1 else 0.9, np.nan)
        paths[m] = tmp_path / f"{m}.npz"
        np.savez(paths[m], positions=pos, wind_speed=wind, start=pos[:, 0], target=pos[:, 3], outcome=np.ones(2, int),
                 steps=np.full(2, 3), slice_u=rng.random((4, 3)).astype(np.float32), slice_z=np.float64(0),
                 grid_origin=np.zeros(3), grid_spacing=np.ones(3), slice_snapshot=np.int64(0), method=m)
    stats = plot_paired_trajectories(paths, cfg["domain"], tmp_path / "paired.png", {})
    assert stats["flow-gtrxl"] == {"mean_height": pytest.approx(0.4), "mean_wind_speed": pytest.approx(0.5)}
    assert stats["flow-gtrxl-zeroflow"]["mean_height"] == pytest.approx(1.2)
    assert (tmp_path / "paired.png").stat().st_size > 10_000
    data = dict(np.load(paths["flow-gtrxl"]))
    del data["wind_speed"]
    np.savez(paths["flow-gtrxl"], **data)
    with pytest.raises(UrbannavError, match="trajectories without wind speeds"):
        plot_paired_trajectories(paths, cfg["domain"], tmp_path / "paired2.png", {})
