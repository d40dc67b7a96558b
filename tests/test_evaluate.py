"""evaluate: the fixed-pair protocol, the per-episode table, every method's controller, bad input."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.env import kernels as K
from urbannav_cli.env.episodes import make_flow
from urbannav_cli.env.vector_env import UrbanFlowNavVec
from urbannav_cli.evaluate.protocol import evaluate_method, evaluation_pairs
from urbannav_cli.evaluate.runner import COLUMNS

from helpers import plan_and_evaluate, smoke_yaml

N_PAIRS = 6


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """A smoke config with 6 pairs, its Zermelo plans, and the straight and zermelo tables."""
    tmp = tmp_path_factory.mktemp("evaluate")
    cfg_path = smoke_yaml(tmp, evaluate={"n_pairs": N_PAIRS, "n_trajectories": 3})
    plans = tmp / "plans"
    tables = {}
    for method, out in plan_and_evaluate(cfg_path, plans, ("straight", "zermelo")).items():
        with open(out) as f:
            tables[method] = list(csv.DictReader(f))
    return {"tmp": tmp, "cfg_path": cfg_path, "cfg": load_config(cfg_path), "plans": plans, "tables": tables}


def test_the_record_names_files_a_clone_has_and_the_config_by_its_hash(setup):
    """The merged config (a logs/ file, never committed) is no recorded input: a fresh clone would find
    every evaluation stale. What the evaluation read of it is the params' "settings" hash."""
    import json

    from urbannav_cli.common.config import section_hash

    record = json.loads((setup["tmp"] / "manifest" / "smoke" / "evaluate-zermelo.json").read_text())
    assert [Path(f["path"]).name for f in record["inputs"]] == ["plans.json", "plans.npz"]
    cfg = setup["cfg"]
    assert record["params"]["settings"] == section_hash(cfg, "domain", "snapshots", "flow", "env", "reward",
                                                        "zermelo", "evaluate")


def test_table_has_every_column_and_terms_sum_to_the_return(setup):
    for rows in setup["tables"].values():
        assert len(rows) == N_PAIRS
        assert tuple(rows[0].keys()) == COLUMNS
        for r in rows:
            terms = sum(float(r[name]) for name in K.TERM_NAMES)
            assert terms == pytest.approx(float(r["return"]), rel=1e-4, abs=1e-3)
            flags = [int(r[c]) for c in ("success", "crash", "out_of_bounds", "timeout")]
            assert sum(flags) == 1 and r["outcome"] in ("success", "crash", "out_of_bounds", "timeout")
            assert 1 <= int(r["steps"]) <= setup["cfg"]["env"]["max_steps"]
            if r["outcome"] == "success":
                assert float(r["d_target_final"]) <= setup["cfg"]["env"]["target_radius"] + 1e-6
                assert float(r["r_terminal"]) >= setup["cfg"]["reward"]["target_bonus"]


def test_every_method_gets_the_same_test_pairs(setup):
    cfg = setup["cfg"]
    pairs = evaluation_pairs(cfg)
    lo, hi = cfg["snapshots"]["test"]
    assert np.all((pairs["snapshot"] >= lo) & (pairs["snapshot"] < hi))
    columns = [[int(r["start_snapshot"]) for r in rows] for rows in setup["tables"].values()]
    assert all(c == pairs["snapshot"].tolist() for c in columns)
    np.testing.assert_array_equal(evaluation_pairs(cfg)["start"], pairs["start"])


def test_trajectories_are_saved_beside_the_table(setup):
    with np.load(setup["tmp"] / "eval" / "zermelo_trajectories.npz") as f:
        positions, steps = f["positions"], f["steps"]
        assert positions.shape == (3, setup["cfg"]["env"]["max_steps"] + 1, 3)
        for pos, n in zip(positions, steps):
            assert np.isfinite(pos[:n + 1]).all() and np.isnan(pos[n + 1:]).all()
        # the wind speed met at every saved position: |u| of the flow there, NaN past the episode's end
        wind = f["wind_speed"]
        assert wind.shape == positions.shape[:2]
        np.testing.assert_array_equal(np.isfinite(wind), np.isfinite(positions[..., 0]))
        cfg, pairs = setup["cfg"], evaluation_pairs(setup["cfg"])
        venv = UrbanFlowNavVec(N_PAIRS, cfg=cfg, flow=make_flow(cfg, None, split="test"), split="test",
                               autoreset=False)
        venv.reset(seed=0, options={k: pairs[k] for k in ("start", "target", "snapshot", "heading")})
        np.testing.assert_allclose(wind[:, 0], np.linalg.norm(venv.batch.flow_now[:3], axis=1))  # at the start
        assert 0.05 < float(np.nanmean(wind)) < 2.0  # of the order of U_inf in the analytic flow
        assert all(np.nanstd(w) > 0 for w in wind)  # it changes along each flight
        # no index in this test: the slice is taken from the packaged analytic flow on its own grid
        assert f["slice_u"].shape == tuple(setup["cfg"]["env"]["analytic_grid_shape"][:2])


def test_open_loop_replay_is_deterministic_and_receding_horizon_replans(setup):
    cfg = setup["cfg"]
    again, _, _ = evaluate_method(cfg, "zermelo", plans_dir=setup["plans"])
    assert [str(o) for o in again["outcome"]] == [r["outcome"] for r in setup["tables"]["zermelo"]]
    table, _, extra = evaluate_method(cfg, "zermelo-mpc", plans_dir=setup["plans"])
    assert extra["replans"] >= N_PAIRS  # at least the first re-plan of every pair
    assert len(table["pair_id"]) == N_PAIRS


def test_straight_line_flies_at_full_thrust_toward_the_target(setup):
    rows = setup["tables"]["straight"]
    # full thrust: propulsion energy speed_max * dt per full step (the ending step may be cut short)
    per_step = setup["cfg"]["env"]["speed_max"] * setup["cfg"]["env"]["dt"]
    for r in rows:
        steps, energy = int(r["steps"]), float(r["energy"])
        assert (steps - 1) * per_step - 1e-6 <= energy <= steps * per_step + 1e-6


def test_refuses_training_snapshots(setup, tmp_path):
    out = tmp_path / "t.csv"
    result = CliRunner().invoke(app, ["evaluate", "--config", str(setup["cfg_path"]), "--method", "straight",
                                      "--split", "train", "--out", str(out)])
    assert result.exit_code != 0 and "training snapshots" in str(result.exception)
    assert not out.exists()


@pytest.mark.parametrize("args, message", [
    (["--method", "lstm", "--checkpoint", "MISSING/checkpoint.pt"], "MISSING/checkpoint.pt: checkpoint not found"),
    (["--method", "lstm"], "--checkpoint"),
    (["--method", "zermelo"], "--plans"),
    (["--method", "zermelo", "--plans", "NOPLANS"], "NOPLANS/plans.npz"),
    (["--method", "dqn"], "--method 'dqn'"),
])
def test_bad_inputs_name_the_problem(setup, tmp_path, args, message):
    out = tmp_path / "t.csv"
    result = CliRunner().invoke(app, ["evaluate", "--config", str(setup["cfg_path"]), "--out", str(out), *args])
    assert isinstance(result.exception, UrbannavError), result.output
    assert message in str(result.exception)
    assert not out.exists()


def test_second_writer_of_a_table_is_refused(setup, tmp_path):
    """`urbannav evaluate` writes its table under the output lock (common/lock.py), as every other
    stage does: while another writer holds it, a second evaluate into the same table stops with the
    one-line error and writes nothing; once released, the same command runs."""
    from urbannav_cli.common.lock import output_lock

    out = tmp_path / "eval" / "straight.csv"
    args = ["evaluate", "--config", str(setup["cfg_path"]), "--method", "straight", "--out", str(out)]
    with output_lock(out):
        result = CliRunner().invoke(app, args)
    assert isinstance(result.exception, UrbannavError), result.output
    assert "straight.csv: another process" in str(result.exception)
    assert "is writing this output" in str(result.exception)
    assert not out.exists() and sorted(p.name for p in out.parent.iterdir()) == []
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert out.exists() and not (out.parent / ".straight.csv.lock").exists()


def test_plans_from_another_config_are_refused(setup, tmp_path):
    other = smoke_yaml(tmp_path, evaluate={"n_pairs": N_PAIRS}, zermelo={"kappa": 3.0})
    with pytest.raises(UrbannavError, match="plans.npz: planned with .* config hash"):
        evaluate_method(load_config(other), "zermelo", plans_dir=setup["plans"])
    more = smoke_yaml(tmp_path, evaluate={"n_pairs": N_PAIRS + 2})
    with pytest.raises(UrbannavError, match=f"holds {N_PAIRS} plans"):
        evaluate_method(load_config(more), "zermelo", plans_dir=setup["plans"])


def test_checkpoint_from_another_env_config_is_refused(setup, tmp_path):
    pytest.importorskip("torch")
    from urbannav_cli.agents.checkpoint import write_checkpoint
    from urbannav_cli.agents.policy import env_config_hash

    ckpt = write_checkpoint(tmp_path / "checkpoint.pt",
                            {"variant": "lstm", "agent": {}, "env_hash": "0" * 16, "normalizer": {}, "model_cfg": {}})
    assert env_config_hash(setup["cfg"]) != "0" * 16
    with pytest.raises(UrbannavError, match=f"{ckpt}: trained with .*config hash"):
        evaluate_method(setup["cfg"], "lstm", checkpoint=ckpt)


def test_an_evaluation_in_another_realisation_gets_its_own_record_name(tmp_path, monkeypatch):
    """A baseline flown in another flow realisation (no --trained-index: its plans come from the profile's
    dataset) once wrote the nominal record's name and overwrote it; an agent's is named from the
    index its checkpoint was trained on."""
    from urbannav_cli.evaluate.cli import flown_realisation, stage_name

    monkeypatch.chdir(tmp_path)
    cfg = {"paths": {"data": "data/default"}}
    home, other = Path("data/default/index"), Path("data/default-seed1/index")
    assert flown_realisation(cfg, None, None) is None
    assert flown_realisation(cfg, home, None) is None
    assert flown_realisation(cfg, other, None) == "default-seed1"
    assert flown_realisation(cfg, other, home) == "default-seed1"
    assert flown_realisation(cfg, home, home) is None
    out = Path("results/study/zeroshot/seed1/straight.csv")
    assert stage_name("straight", out, "nominal", flown_realisation(cfg, other, None)) == \
        "evaluate-realisation-default-seed1-straight"
    assert stage_name("lstm", Path("lstm_s3.csv"), "nominal", flown_realisation(cfg, other, home)) == \
        "evaluate-realisation-default-seed1-lstm-s3"
    assert stage_name("straight", Path("results/study/eval/straight.csv")) == "evaluate-straight"
