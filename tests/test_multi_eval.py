"""The evaluation against N (docs/multi.md, "Evaluation against N"): the fixed N-UAV sets, agents
trained alone (zero-shot) and together, the Zermelo plans made alone and flown together, the
report section, and the one-line errors of the evaluate.airspace keys. Analytic flow, smoke sizes."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.config import deep_merge, load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.env.episodes import sample_pairs
from urbannav_cli.evaluate.airspace import airspace_sets, alone_config, evaluate_airspace
from urbannav_cli.evaluate.protocol import evaluate_method

REPO = Path(__file__).resolve().parents[1]
SETS = {"n_uavs_list": [1, 2, 4], "n_airspaces": 3}
TINY = {"ppo": {"num_envs": 4, "num_steps": 8, "total_timesteps": 64, "num_minibatches": 2, "checkpoint_every": 1}}


def profile(tmp: Path, n_uavs: int = 2, neighbours: int = 0) -> dict:
    """The smoke profile flying airspaces of ``n_uavs``, its manifest in ``tmp``."""
    return {**yaml.safe_load((REPO / "config" / "smoke.yaml").read_text()),
            "profile": "smoke-multi", "env": {"airspace": {"n_uavs": n_uavs, "separation": 0.3, "neighbours": neighbours}},
            "evaluate": {"n_pairs": 3, "n_trajectories": 2, "airspace": SETS}}


def write_profile(tmp: Path, name: str, content: dict) -> Path:
    content = deep_merge(content, {"paths": {"manifest": str(tmp / "manifest"), "results": str(tmp / "results")}})
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(content))
    return path


def invoke(args: list):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result


def read(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("multi")
    return load_config(write_profile(tmp, "multi", profile(tmp)))


def test_the_one_uav_set_is_the_single_uav_protocols_first_pairs(cfg):
    one, pairs = airspace_sets(cfg, 1, 3, 12345), sample_pairs(cfg, 3, 12345)
    for key in pairs:
        np.testing.assert_array_equal(one[key], pairs[key])


def test_the_sets_keep_the_starts_apart_on_one_snapshot(cfg):
    sets = airspace_sets(cfg, 4, 3, 12345)
    start = sets["start"].reshape(3, 4, 3)
    gaps = np.linalg.norm(start[:, :, None] - start[:, None], axis=-1)[:, ~np.eye(4, dtype=bool)]
    assert gaps.min() >= 0.3
    assert (sets["snapshot"].reshape(3, 4) == sets["snapshot"].reshape(3, 4)[:, :1]).all()


@pytest.fixture(scope="module")
def straight(cfg):
    return evaluate_airspace(cfg, "straight")


def test_the_straight_line_alone_is_the_single_uav_evaluation_and_together_it_conflicts(cfg, straight):
    table, trajectories, extra = straight
    assert extra["skipped_n_uavs"] == [] and sorted(set(table["n_uavs"])) == [1, 2, 4]
    single = evaluate_method(alone_config(cfg), "straight")[0]
    one = table["n_uavs"] == 1
    for key in ("outcome", "steps", "return", "energy"):
        np.testing.assert_array_equal(table[key][one], single[key])
    four = table["n_uavs"] == 4
    assert (table["uav"][four] == np.tile(np.arange(4), 3)).all()
    assert table["conflict"][one].sum() == 0
    assert table["conflict"][four].sum() >= 2  # a conflict ends two episodes
    flagged = (table["outcome"] == "conflict").astype(int)
    np.testing.assert_array_equal(flagged, table["conflict"])
    assert trajectories["positions_n4"].shape[0] == 3 * 4 and trajectories["conflict_n4"].any()  # all 3 airspaces kept


def test_near_others_is_the_distance_to_the_nearest_other_uav_flown_in_its_airspace():
    from urbannav_cli.evaluate.runner import near_others

    positions = np.array([[0, 0, 0], [3, 0, 0], [0, 4, 0], [9, 9, 9],  # airspace 0
                          [0, 0, 0], [1, 0, 0], [5, 5, 5], [7, 5, 5]], float)  # airspace 1: UAVs 5 and 7 not flown
    flown = np.array([1, 1, 1, 1, 1, 0, 1, 0], bool)
    nearest = near_others(positions, flown, 4)
    np.testing.assert_allclose(nearest[:4], [3, 3, 4, np.linalg.norm([9, 5, 9])])  # UAV 3: nearest is UAV 2
    np.testing.assert_allclose(nearest[[4, 6]], [np.sqrt(75)] * 2)  # UAV 5 at 1 h of UAV 4 is not flown
    assert np.isinf(nearest[[5, 7]]).all()


def test_the_near_columns_agree_with_the_trajectories_of_the_kept_airspace(cfg, straight):
    from urbannav_cli.evaluate.runner import NEAR_SEPARATIONS

    table, trajectories, _ = straight
    one, four = table["n_uavs"] == 1, table["n_uavs"] == 4
    assert np.isinf(table["closest"][one]).all() and (table["near_steps"][one] == 0).all()
    sep = float(cfg["env"]["airspace"]["separation"])
    assert np.isfinite(table["closest"][four]).all()
    assert (table["closest"][table["conflict"] == 1] < NEAR_SEPARATIONS * sep).all()
    positions = trajectories["positions_n4"][:4]  # airspace 0 of N = 4: its UAVs flown while not NaN
    steps = positions.shape[1]
    d = np.linalg.norm(positions[:, None, 1:] - positions[None, :, 1:], axis=-1)  # (4, 4, steps - 1)
    d[np.eye(4, dtype=bool)] = np.inf
    expected = np.nanmin(np.where(np.isnan(d), np.inf, d), axis=(1, 2))
    np.testing.assert_allclose(table["closest"][four][:4], expected)
    near = (np.where(np.isnan(d), np.inf, d).min(axis=1) < NEAR_SEPARATIONS * sep).sum(axis=1)
    np.testing.assert_array_equal(table["near_steps"][four][:4], near)
    assert steps == int(cfg["env"]["max_steps"]) + 1
    thrust_near, was_near = table["thrust_near"][four], table["near_steps"][four] > 0
    assert was_near.any() and np.isclose(thrust_near[was_near], float(cfg["env"]["speed_max"])).all()  # full thrust
    assert np.isnan(thrust_near[~was_near]).all()


@pytest.fixture(scope="module")
def runs(tmp_path_factory, cfg):
    """lstm trained alone (the profile with one UAV) and together with one neighbour observed (two steps each)."""
    from urbannav_cli.agents.train import train

    tmp = tmp_path_factory.mktemp("runs")
    alone = deep_merge(alone_config(cfg), {"agents": TINY})
    together = deep_merge(load_config(write_profile(tmp, "together", profile(tmp, 2, 1))), {"agents": TINY})
    train(alone, "lstm", 0, tmp / "alone", show_progress=False)
    train(together, "lstm", 0, tmp / "together", show_progress=False)
    return tmp, together


def test_an_agent_trained_alone_flies_every_n_zero_shot_and_is_refused_as_trained_together(cfg, runs):
    tmp, _ = runs
    table, _, extra = evaluate_airspace(cfg, "lstm", checkpoint=tmp / "alone" / "checkpoint.pt", alone=True)
    assert sorted(set(table["n_uavs"])) == [1, 2, 4] and extra["alone"]
    with pytest.raises(UrbannavError, match="config hash"):
        evaluate_airspace(cfg, "lstm", checkpoint=tmp / "alone" / "checkpoint.pt")


def test_an_agent_observing_a_neighbour_is_flown_where_it_has_one(runs):
    tmp, together = runs
    table, _, extra = evaluate_airspace(together, "lstm", checkpoint=tmp / "together" / "checkpoint.pt")
    assert extra["skipped_n_uavs"] == [1] and sorted(set(table["n_uavs"])) == [2, 4]


@pytest.fixture(scope="module")
def airspace_plans(tmp_path_factory):
    """(the profile's path, the plans ``urbannav zermelo --airspace`` made for its sets, each UAV alone)."""
    tmp = tmp_path_factory.mktemp("plans")
    config, plans = write_profile(tmp, "multi", profile(tmp)), tmp / "plans"
    result = invoke(["zermelo", "--config", config, "--airspace", "--out", plans])
    assert result.exit_code == 0, result.output
    return config, plans


def test_zermelo_plans_made_alone_fly_together_and_other_plans_are_refused(tmp_path, airspace_plans):
    config, plans = airspace_plans
    single = tmp_path / "single"
    out = tmp_path / "airspace" / "zermelo.csv"
    result = invoke(["evaluate-airspace", "--config", config, "--method", "zermelo", "--plans", plans, "--out", out])
    assert result.exit_code == 0, result.output
    rows = read(out)
    assert len(rows) == 3 * (1 + 2 + 4) and {r["n_uavs"] for r in rows} == {"1", "2", "4"}
    assert invoke(["zermelo", "--config", config, "--n-pairs", "3", "--out", single]).exit_code == 0
    result = invoke(["evaluate-airspace", "--config", config, "--method", "zermelo", "--plans", single,
                     "--out", tmp_path / "other.csv"])
    assert isinstance(result.exception, UrbannavError) and "plans.npz" in str(result.exception)


def test_zermelo_replanned_around_the_others_flies_from_the_cli_and_alone_is_the_single_uav_zermelo_mpc(
        tmp_path, airspace_plans):
    """zermelo-mpc: the plans made alone re-planned with the others as obstacles; at N = 1 there are no
    others, and its rows are the single-UAV protocol's zermelo-mpc on the same (first) pairs."""
    import json

    from urbannav_cli.evaluate.runner import write_table

    config, plans = airspace_plans
    out = tmp_path / "airspace" / "zermelo-mpc.csv"
    result = invoke(["evaluate-airspace", "--config", config, "--method", "zermelo-mpc", "--plans", plans,
                     "--out", out])
    assert result.exit_code == 0, result.output
    rows = read(out)
    assert len(rows) == 3 * (1 + 2 + 4) and {r["n_uavs"] for r in rows} == {"1", "2", "4"}
    cfg = load_config(config)
    record = Path(cfg["paths"]["manifest"]) / "smoke-multi" / "evaluate-airspace-zermelo-mpc.json"
    params = json.loads(record.read_text())["params"]
    by_n = params["replans_by_n"]
    assert sorted(by_n) == ["1", "2", "4"] and params["replan_every"] == cfg["zermelo"]["replan_every"]
    assert params["replans"] == sum(n["replans"] for n in by_n.values()) and by_n["4"]["replans"] >= 12
    assert params["replan_seconds"] > 0
    assert params["replan_seconds"] == pytest.approx(sum(n["replan_seconds"] for n in by_n.values()))
    single, _, extra = evaluate_method(alone_config(cfg), "zermelo-mpc", plans_dir=plans)
    assert by_n["1"]["replans"] == extra["replans"] and by_n["1"]["cubes_left_out"] == 0
    write_table(tmp_path / "single.csv", single)
    for together, alone in zip([r for r in rows if r["n_uavs"] == "1"], read(tmp_path / "single.csv"), strict=True):
        for key in ("outcome", "steps", "return", "energy", "path_length", "d_target_final"):
            assert together[key] == alone[key], key


def test_the_report_section_has_the_table_against_n_and_the_picture(tmp_path, cfg, straight, runs):
    from urbannav_cli.evaluate.airspace import TABLE_COLUMNS
    from urbannav_cli.evaluate.runner import write_table
    from urbannav_cli.report.airspace import build_airspace_report

    tmp, _ = runs
    results = tmp_path / "results"
    (results / "airspace" / "alone").mkdir(parents=True)
    write_table(results / "airspace" / "straight.csv", straight[0], TABLE_COLUMNS)
    write_table(results / "airspace" / "zermelo-mpc.csv", straight[0], TABLE_COLUMNS)  # a stand-in: its row
    np.savez(results / "airspace" / "straight_trajectories.npz", **straight[1])
    np.savez(results / "airspace" / "zermelo_trajectories.npz", **straight[1])  # a stand-in for the plans made alone
    (results / "airspace" / "together").mkdir()
    for seed in (0, 1):  # the same run twice: two "seeds" with no spread between them
        table, traj, _ = evaluate_airspace(cfg, "lstm", checkpoint=tmp / "alone" / "checkpoint.pt", alone=True)
        write_table(results / "airspace" / "alone" / f"lstm_s{seed}.csv", table, TABLE_COLUMNS)
        np.savez(results / "airspace" / "alone" / f"lstm_s{seed}_trajectories.npz", **traj)
        # a stand-in "trained together" lstm: the straight line's table, so the difference is known
        write_table(results / "airspace" / "together" / f"lstm_s{seed}.csv", straight[0], TABLE_COLUMNS)
    metrics = build_airspace_report(cfg, results, tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert "| Method | N = 1 | N = 2 | N = 4 |" in text and "trained alone, zero-shot (2 seeds)" in text
    assert "| Zermelo receding horizon, others as obstacles |" in text
    assert list(metrics["airspace"]["rows"])[-2:] == ["baseline/zermelo-mpc", "baseline/straight"]
    four = straight[0]["n_uavs"] == 4
    row = metrics["airspace"]["rows"]["baseline/straight"]["rates"]["conflict"][4]
    assert row["mean"] == pytest.approx(100 * straight[0]["conflict"][four].mean())
    assert row["low"] <= row["mean"] <= row["high"]
    assert (tmp_path / "airspace_trajectories.png").stat().st_size > 10_000
    # the picture's airspace is the baseline's first with a conflict; both panels show its UAV-episodes
    figure = metrics["airspace"]["figure"]
    first = int(np.argmax(straight[1]["conflict_n4"].reshape(3, 4, -1).any(axis=(1, 2))))
    assert figure["airspace"] == first and [f["label"] for f in figure["panels"]] == [
        "Zermelo, plans made alone", "lstm_s0, trained alone, zero-shot"]
    assert figure["panels"][0]["conflict_steps"] == straight[1]["conflict_n4"][4 * first:4 * first + 4].sum()
    # together minus alone: the straight line's success minus the lstm's, on the same UAV-episodes
    diff = metrics["airspace"]["together_minus_alone"]["lstm"][4]
    assert diff["difference"] == pytest.approx(100 * (straight[0]["success"][four].mean() - table["success"][four].mean()))
    assert diff["low"] <= diff["difference"] <= diff["high"] and "Trained together minus trained alone" in text
    # near each other: the flags of the table, and the straight line never changes its thrust
    near = metrics["airspace"]["near"][4]["baseline/straight"]
    came = straight[0]["near_steps"][four] > 0
    assert near["near"]["mean"] == pytest.approx(100 * came.mean())
    assert near["conflict_when_near"]["n"] == came.sum()
    assert near["conflict_when_near"]["mean"] == pytest.approx(100 * straight[0]["conflict"][four][came].mean())
    assert near["thrust_near_minus_mean"]["mean"] == pytest.approx(0.0, abs=1e-5)
    assert near["closest_median"] == pytest.approx(np.median(straight[0]["closest"][four]), rel=1e-5)  # 6 digits
    assert "Near each other, N = 4" in text and (tmp_path / "airspace_closest.png").stat().st_size > 10_000


@pytest.mark.parametrize("change, key", [
    ({"n_uavs_list": [0, 2]}, "evaluate.airspace.n_uavs_list"),
    ({"n_uavs_list": []}, "evaluate.airspace.n_uavs_list"),
    ({"n_uavs_list": [2, 2]}, "evaluate.airspace.n_uavs_list"),
    ({"n_uavs_list": [1, "four"]}, "evaluate.airspace.n_uavs_list"),
    ({"n_uavs_list": [1, 100000]}, "evaluate.airspace.n_uavs_list"),
    ({"n_airspaces": 0}, "evaluate.airspace.n_airspaces"),
    ({"n_airspaces": 2.5}, "evaluate.airspace.n_airspaces"),
    ({"n_pairs": 1}, "evaluate.airspace.n_pairs"),
])
def test_bad_evaluate_airspace_keys_are_one_line_errors_naming_the_key(tmp_path, change, key):
    config = write_profile(tmp_path, "bad", deep_merge(profile(tmp_path), {"evaluate": {"airspace": change}}))
    out = tmp_path / "out.csv"
    result = invoke(["evaluate-airspace", "--config", config, "--method", "straight", "--out", out])
    assert isinstance(result.exception, UrbannavError), result.output
    message = str(result.exception)
    assert "\n" not in message and key in message, message
    assert not out.exists()


def test_the_learning_curves_of_airspace_runs_add_the_conflict_rate(tmp_path):
    """episodes.csv of an airspace run has a conflict column: its moving average is a fourth panel."""
    from urbannav_cli.report.figures import plot_learning_curves
    from urbannav_cli.report.metrics import learning_curves

    n = 400
    flags = (np.arange(n) % 10 == 0).astype(float)  # one conflict in ten episodes
    log = {"iteration": np.arange(n), "global_step": 64 * np.arange(n), "return": np.linspace(-50, 90, n),
           "success": 1 - flags, "crash": np.zeros(n)}
    alone = learning_curves({"mlp": {0: log}}, window=100)
    together = learning_curves({"mlp": {0: {**log, "conflict": flags}}}, window=100)
    assert "conflict" not in alone["mlp"][0]
    np.testing.assert_allclose(together["mlp"][0]["conflict"][~np.isnan(together["mlp"][0]["conflict"])], 0.1)
    import matplotlib.image

    for name, curves in (("alone.png", alone), ("together.png", together)):
        plot_learning_curves(curves, tmp_path / name, 100)
    heights = [matplotlib.image.imread(tmp_path / name).shape[0] for name in ("alone.png", "together.png")]
    assert heights[1] > heights[0] * 1.3  # four panels against three
