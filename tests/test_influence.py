"""influence: the flow variants, the straight line in still air, the changed-outcome fraction, the
velocity change over Δt, the CLI and the report section, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.env.episodes import make_flow
from urbannav_cli.evaluate import influence as I
from urbannav_cli.evaluate.protocol import evaluation_pairs
from urbannav_cli.flow.dense import from_function
from urbannav_cli.report import influence as R

from helpers import smoke_yaml

N_PAIRS = 6


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("influence")
    cfg_path = smoke_yaml(tmp, evaluate={"n_pairs": N_PAIRS})
    cfg = load_config(cfg_path)
    return {"tmp": tmp, "cfg_path": cfg_path, "cfg": cfg, "flow": make_flow(cfg, None, split="test"),
            "pairs": evaluation_pairs(cfg)}


def test_variants_keep_the_grid_and_time_axis_and_replace_only_the_data(setup):
    flow, cfg = setup["flow"], setup["cfg"]
    assert np.abs(flow.data).max() > 0.1  # the real flow is not still
    still = I.still_air(flow)
    assert still.data.dtype == np.float32 and still.data.shape == flow.data.shape
    assert not np.any(still.data) and np.all(np.signbit(still.data) == 0)  # exactly +0.0 everywhere
    uniform = I.uniform_wind(flow, cfg["influence"]["uniform_wind"])
    np.testing.assert_array_equal(uniform.data, np.broadcast_to(np.float32([1, 0, 0]), flow.data.shape))
    for v in (still, uniform, I.time_mean(flow)):
        assert (v.t0, v.dt, v.first_snapshot, v.n_times) == (flow.t0, flow.dt, flow.first_snapshot, flow.n_times)
        np.testing.assert_array_equal(v.origin, flow.origin)
        np.testing.assert_array_equal(v.spacing, flow.spacing)
    assert [name for name, _ in I.flow_variants(flow, cfg)] == list(I.VARIANTS)
    with pytest.raises(UrbannavError, match="flow variant 'gusty'"):
        I.flow_variant(flow, "gusty", cfg)


def test_time_mean_is_the_numpy_mean_of_the_split(setup):
    flow = setup["flow"]
    mean = I.time_mean(flow)
    expected = np.mean(np.asarray(flow.data), axis=0, dtype=np.float64).astype(np.float32)
    for n in range(flow.n_times):
        np.testing.assert_array_equal(mean.data[n], expected)
    np.testing.assert_allclose(mean.data[0], np.mean(flow.data, axis=0), rtol=1e-6, atol=1e-7)
    assert not np.array_equal(mean.data[0], flow.data[0])  # the split is unsteady: the mean differs


def test_straight_line_in_still_air_flies_straight_at_v_max(setup):
    """u_flow = 0 ⇒ u_g = V_max e(ψ, ϑ): each full step covers exactly V_max Δt, energy equals path
    length, and a UAV that starts facing its target stays on the start–target line."""
    cfg, flow, pairs = setup["cfg"], I.still_air(setup["flow"]), dict(setup["pairs"])
    d = pairs["target"] - pairs["start"]
    pairs["heading"] = np.stack([np.arctan2(d[:, 2], d[:, 0]), np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2]))], 1)
    table, traj = I.fly(cfg, flow, pairs, I.straight_controller(cfg), "flat")
    step = cfg["env"]["speed_max"] * cfg["env"]["dt"]
    np.testing.assert_allclose(table["energy"], table["path_length"], rtol=1e-12)
    checked = 0
    for i in range(N_PAIRS):
        m = int(traj["steps"][i]) - 1  # full steps (the last may be cut short by the outcome)
        x = traj["positions"][i, : m + 1]
        np.testing.assert_allclose(np.linalg.norm(np.diff(x, axis=0), axis=1), step, rtol=1e-9)
        unit = d[i] / np.linalg.norm(d[i])
        off_line = (x - pairs["start"][i]) - np.outer((x - pairs["start"][i]) @ unit, unit)
        assert np.abs(off_line).max() < 1e-5
        checked += m
        assert table["energy"][i] <= int(traj["steps"][i]) * step * (1 + 1e-12)
    assert checked > 10


def test_changed_fraction_is_zero_when_the_variant_is_the_real_flow(setup, monkeypatch):
    cfg, flow, pairs = setup["cfg"], setup["flow"], setup["pairs"]
    monkeypatch.setattr(I, "flow_variant", lambda real, name, cfg, mean=None: real)
    summary, columns = I.diagnose(cfg, flow, pairs, log=lambda line: None)
    for name in ("time_mean", "uniform", "still"):
        assert summary["straight"][name]["changed"]["k"] == 0
        assert summary["straight"][name]["changed"]["n"] == N_PAIRS
        np.testing.assert_array_equal(columns[f"straight_{name}"], columns["straight_real"])


def test_changed_outcomes_counts_differences_and_wilson_interval_is_exact():
    c = I.changed_outcomes(np.array(["success", "crash", "timeout", "success"]),
                           np.array(["success", "success", "timeout", "crash"]))
    assert (c["k"], c["n"], c["fraction"]) == (2, 4, 0.5)
    # Wilson 95 % intervals (z = 1.96): 0/10 → [0, 0.2775], 5/10 → [0.2366, 0.7634]
    np.testing.assert_allclose(I.wilson_interval(0, 10), (0.0, 0.27753), atol=1e-5)
    np.testing.assert_allclose(I.wilson_interval(5, 10), (0.23659, 0.76341), atol=1e-5)
    with pytest.raises(UrbannavError, match="different length"):
        I.changed_outcomes(np.array(["success"]), np.array(["success", "crash"]))


def test_velocity_change_of_a_flow_linear_in_time_is_a_dt():
    """u = (a t, 0, 0): cubic-in-time interpolation is exact, so |Δu| = a Δt everywhere and along any path."""
    a, dt = 0.8, 0.0875
    times = np.arange(12) * dt
    flow = from_function(lambda x, y, z, t: (a * t + 0 * x, 0 * x, 0 * x), [0, 0, 0], [2, 1, 1], (9, 5, 5), times)
    points = np.array([[0.3, 0.2, 0.4], [1.7, 0.9, 0.1]])
    e = I.eulerian_rms_change(flow, points, dt)
    assert e["n_times"] == 11 and e["n_points"] == 2
    np.testing.assert_allclose(e["rms"], a * dt, rtol=1e-5)
    positions = np.full((2, 7, 3), np.nan)  # episode i has steps[i] + 1 positions
    positions[0, :6] = np.linspace([0.1, 0.1, 0.1], [1.9, 0.9, 0.9], 6)
    positions[1, :4] = [0.5, 0.5, 0.5]
    lag = I.lagrangian_rms_change(flow, positions, np.array([5, 3]), np.array([0.0, 2 * dt]), dt,
                                  mean_flow=I.time_mean(flow))
    assert lag["n_steps"] == (5 - 1) + (3 - 1)  # each episode's last step is left out
    np.testing.assert_allclose(lag["rms"], a * dt, rtol=1e-5)
    assert lag["rms_mean"] < 1e-12  # the time-mean field is steady and uniform here (round-off only)
    np.testing.assert_allclose(lag["rms_fluctuation"], a * dt, rtol=1e-5)
    assert I.eulerian_rms_change(I.time_mean(flow), points, dt)["rms"] < 1e-12


@pytest.fixture(scope="module")
def trained(setup):
    pytest.importorskip("torch")
    from urbannav_cli.agents.train import train

    train_dir = setup["tmp"] / "train"
    train(setup["cfg"], "lstm", 0, train_dir / "lstm_s0", total_timesteps=256, show_progress=False)
    return train_dir


@pytest.mark.slow  # trains a tiny agent first (~30-50 s on a loaded 2-core machine)
def test_cli_writes_the_diagnostic_and_the_report_shows_it(setup, trained, tmp_path):
    out = tmp_path / "results" / "influence"
    result = CliRunner().invoke(app, ["influence", "--config", str(setup["cfg_path"]), "--train", str(trained),
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads((out / "influence.json").read_text())
    assert data["n_pairs"] == N_PAIRS
    for name in ("time_mean", "uniform", "still"):
        c = data["straight"][name]["changed"]
        assert c["n"] == N_PAIRS and 0 <= c["ci95"][0] <= c["fraction"] <= c["ci95"][1] <= 1
    agent = data["agents"]["lstm_s0"]
    assert agent["variant"] == "lstm" and set(agent) >= {"real", "time_mean", "still"}
    assert agent["time_mean"]["changed"]["n"] == N_PAIRS
    vc = data["velocity_change"]
    assert vc["eulerian"]["n_points"] > 0 and vc["eulerian"]["rms"] > 0
    assert set(vc["lagrangian"]) == {"straight", "lstm_s0"}
    assert (out / "outcomes.csv").read_text().splitlines()[0].split(",")[:2] == ["pair_id", "straight_real"]
    # the report section states the fractions with their counts
    parts, read, figure = R.add_section([("heading", "Env, reward and Zermelo constants used")], out.parent, tmp_path)
    assert read == data and figure == R.FIGURE and (tmp_path / R.FIGURE).stat().st_size > 5000
    assert parts[-1] == ("heading", "Env, reward and Zermelo constants used")  # inserted before the constants
    text = json.dumps(parts)
    s = data["straight"]["still"]["changed"]
    assert f"({s['k']}/{N_PAIRS})" in text and "Does the wind matter?" in text
    assert R.add_section([], tmp_path / "nothing", tmp_path) == ([], None, None)


@pytest.mark.slow  # the trained fixture
def test_per_agent_records_merge_into_the_same_diagnostic_as_one_run(setup, trained, tmp_path):
    """``--run`` (one agent, one record file) then ``--record`` (merge) writes the same influence.json and
    outcomes.csv, byte for byte, as ``--train`` flying every agent in one process; a record made for other
    pairs, a damaged record, a run given twice and mixed options are one-line errors with no output."""
    runner = CliRunner()
    cfg_path = str(setup["cfg_path"])

    def invoke(*args):
        return runner.invoke(app, ["influence", "--config", cfg_path, *args])

    whole, merged = tmp_path / "whole", tmp_path / "merged"
    assert invoke("--train", str(trained), "--out", str(whole)).exit_code == 0
    record = tmp_path / "records" / "lstm_s0.json"
    result = invoke("--run", str(trained / "lstm_s0"), "--out", str(record))
    assert result.exit_code == 0, result.output
    data = json.loads(record.read_text())
    assert data["run"] == "lstm_s0" and set(data["outcomes"]) == {"real", "time_mean", "still"}
    assert len(data["outcomes"]["real"]) == N_PAIRS and len(data["flow_sha256"]) == 16
    result = invoke("--record", str(record), "--out", str(merged))
    assert result.exit_code == 0, result.output
    for name in ("influence.json", "outcomes.csv"):
        assert (merged / name).read_bytes() == (whole / name).read_bytes(), name

    out = tmp_path / "bad"

    def refused(message, *args):
        result = invoke(*args, "--out", str(out))
        assert isinstance(result.exception, UrbannavError), result.output
        assert message in str(result.exception) and "\n" not in str(result.exception), str(result.exception)
        assert not out.exists()

    for key, value in (("n_pairs", N_PAIRS + 1), ("flow_sha256", "0" * 16), ("agent_flows", ["real", "still"])):
        other = tmp_path / f"other_{key}.json"
        other.write_text(json.dumps({**data, key: value}))
        refused(f"other_{key}.json: {key} is {value!r}, this diagnostic's is", "--record", str(other))
    lacking = tmp_path / "lacking.json"
    lacking.write_text(json.dumps({k: v for k, v in data.items() if k != "lagrangian"}))
    refused("lacking.json: missing key 'lagrangian'", "--record", str(lacking))
    short = tmp_path / "short.json"
    short.write_text(json.dumps({**data, "outcomes": {**data["outcomes"], "still": ["success"]}}))
    refused(f"short.json: outcomes.still is not a list of {N_PAIRS} outcomes", "--record", str(short))
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    refused("broken.json: not a readable JSON file", "--record", str(broken))
    refused("nowhere.json: per-agent influence record not found", "--record", str(tmp_path / "nowhere.json"))
    refused("run 'lstm_s0' given twice", "--train", str(trained), "--record", str(record))
    refused("--run flies one agent", "--run", str(trained / "lstm_s0"), "--record", str(record))
    result = invoke("--run", str(trained / "lstm_s0"), "--out", str(tmp_path / "record_dir"))
    assert "with --run the output is the record's JSON file" in str(result.exception)


def test_bad_inputs_give_one_line_errors(setup, tmp_path):
    cfg_path = str(setup["cfg_path"])
    runner = CliRunner()
    out = tmp_path / "out"
    empty = tmp_path / "train"
    (empty / "lstm_s0").mkdir(parents=True)
    cases = [(["--train", str(tmp_path / "nope")], "nope: training directory not found"),
             (["--train", str(empty)], "lstm_s0/checkpoint.pt: checkpoint not found"),
             (["--run", str(empty / "lstm_s0")], "lstm_s0/checkpoint.pt: checkpoint not found"),
             (["--index", str(tmp_path / "noindex")], "noindex: flow index not found")]
    for args, message in cases:
        result = runner.invoke(app, ["influence", "--config", cfg_path, "--out", str(out), *args])
        assert isinstance(result.exception, UrbannavError), result.output
        assert message in str(result.exception) and "\n" not in str(result.exception)
        assert not out.exists()
    (empty / "lstm_s0").rmdir()
    with pytest.raises(UrbannavError, match="train: no training runs"):
        I.find_runs(empty)
    # the report refuses a broken influence.json, naming the file and the key
    table = tmp_path / "results" / "influence" / "influence.json"
    table.parent.mkdir(parents=True)
    table.write_text("{not json")
    with pytest.raises(UrbannavError, match="influence.json: not a readable JSON file"):
        R.read_influence(tmp_path / "results")
    table.write_text(json.dumps({"n_pairs": 3, "seed": 1, "uniform_wind": [1, 0, 0], "straight": {}}))
    with pytest.raises(UrbannavError, match="influence.json: missing key 'straight.real.success'"):
        R.read_influence(tmp_path / "results")


def test_navigation_points_are_the_fluid_grid_points_of_the_boxes(setup):
    from urbannav_cli.env.kernels import in_solid
    from urbannav_cli.env.params import env_spec

    cfg, flow = setup["cfg"], setup["flow"]
    spec = env_spec(cfg)
    points = I.navigation_points(flow, cfg)
    axes = [flow.origin[a] + flow.spacing[a] * np.arange(flow.data.shape[1 + a]) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    lo = np.minimum(spec.start_box[:, 0], spec.target_box[:, 0])
    hi = np.maximum(spec.start_box[:, 1], spec.target_box[:, 1])
    expected = [p for p in grid if np.all((p >= lo) & (p <= hi)) and not in_solid(p[0], p[1], p[2], spec.buildings)]
    np.testing.assert_array_equal(points, np.array(expected))
    assert len(points) < len(grid)


def test_agent_flows_must_be_known_variants(setup):
    from urbannav_cli.common.config import deep_merge

    cfg = deep_merge(setup["cfg"], {"influence": {"agent_flows": ["time_mean", "gusty"]}})
    with pytest.raises(UrbannavError, match="influence.agent_flows: 'gusty' is not one of"):
        I.diagnose(cfg, setup["flow"], setup["pairs"], log=lambda line: None)


def test_a_checkpoint_from_another_config_fails_before_any_flight(setup, tmp_path):
    pytest.importorskip("torch")
    from urbannav_cli.agents.checkpoint import write_checkpoint

    write_checkpoint(tmp_path / "lstm_s0" / "checkpoint.pt",
                     {"variant": "lstm", "agent": {}, "env_hash": "0" * 16, "normalizer": {}, "model_cfg": {}})
    flown = []
    with pytest.raises(UrbannavError, match="checkpoint.pt: trained with .*config hash"):
        I.diagnose(setup["cfg"], setup["flow"], setup["pairs"], I.find_runs(tmp_path), log=flown.append)
    assert flown == []  # nothing was flown before the refusal


def test_report_summarises_the_agents_per_variant_over_their_seeds(tmp_path):
    """Two seeds of one variant and one of another: the per-variant table gives the mean and the worst
    and best seed, the success lost in the time-mean field per seed, and the figure draws one bar per
    variant and flow."""

    def stat(k, n=200):
        return {"k": k, "n": n, "fraction": k / n, "ci95": [max(0.0, k / n - 0.05), min(1.0, k / n + 0.05)]}

    def agent(variant, real, mean, changed):
        return {"variant": variant, "real": {"success": stat(real)},
                "time_mean": {"success": stat(mean), "changed": stat(changed)}}

    data = {"n_pairs": 200, "agents": {"lstm_s0": agent("lstm", 190, 180, 20), "lstm_s1": agent("lstm", 170, 172, 10),
                                       "mlp_s0": agent("mlp", 100, 100, 0)},
            "straight": {"real": {"success": stat(50)}, "time_mean": {"success": stat(60), "changed": stat(30)}}}
    assert R.variant_groups(data) == {"lstm": ["lstm_s0", "lstm_s1"], "mlp": ["mlp_s0"]}
    header, rows = R.agents_summary_table(data)
    assert header[:3] == ["variant", "seeds", "success %, real flow"]
    lstm = rows[0]
    assert lstm[1] == "2" and lstm[2] == "90.0 [85.0, 95.0]"  # 190/200 and 170/200
    assert lstm[3] == "88.0 [86.0, 90.0]" and lstm[4] == "7.5 [5.0, 10.0]"
    assert lstm[5] == "+5.0, -1.0"
    assert rows[1][1:3] == ["1", "50.0 [50.0, 50.0]"]
    import matplotlib.pyplot as plt

    bars = []
    real_barh = plt.Axes.barh
    plt.Axes.barh = lambda self, y, width, *a, **k: bars.append(round(width, 6)) or real_barh(self, y, width, *a, **k)
    try:
        R.plot_influence(data, tmp_path / "influence.png")
    finally:
        plt.Axes.barh = real_barh
    assert bars == [15.0, 7.5, 0.0]  # the straight line, then one bar per variant: the mean over its seeds
    assert (tmp_path / "influence.png").stat().st_size > 5000
