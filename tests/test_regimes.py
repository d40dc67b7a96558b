"""The regime map (``urbannav regimes``, report/regimes.py): every regime profile's committed tables
read with the study's statistics, the wind direction from the boxes, the key verdicts, the transfer
tables, the figure and the page; bad input is a one-line error with no partial output."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.report.regimes import regime_summary, wind_direction

from helpers import smoke_yaml, write_eval

N = 200
HEADWIND_BOXES = {"start_box": [[2.2, 4.6], [0.1, 1.5], [-0.8, 0.8]], "target_box": [[-1.8, -0.6], [0.1, 1.5], [-0.8, 0.8]]}


def _regime(tmp, name, env, agents, baselines, transfer=None):
    """A regime profile ``name`` over the smoke dataset with eval tables: ``agents`` {method: [rates]}
    (one table per seed; pair i solved when i < rate × N / 100), ``baselines`` {method: rate}."""
    res = tmp / name
    path = smoke_yaml(tmp, env=env, paths={"results": str(res)})
    raw = yaml.safe_load(path.read_text())
    raw["profile"] = f"regime-{name}"
    if transfer:
        raw["evaluate"] = {"conditions": {c: {"regime": str(p)} for c, p in transfer.items()},
                           "zero_shot": list(transfer)}
    profile = tmp / f"{name}.yaml"
    profile.write_text(yaml.safe_dump(raw))
    path.unlink()
    rng = np.random.default_rng(0)
    (res / "eval").mkdir(parents=True)
    for method, rates in agents.items():
        for seed, r in enumerate(rates):
            write_eval(res / "eval" / f"{method}_s{seed}.csv", np.arange(N) < r * N // 100, rng)
            for c in transfer or {}:
                (res / "zeroshot" / c).mkdir(parents=True, exist_ok=True)
                write_eval(res / "zeroshot" / c / f"{method}_s{seed}.csv", np.arange(N) < (r - 30) * N // 100, rng)
    for method, r in baselines.items():
        write_eval(res / "eval" / f"{method}.csv", np.arange(N) < r * N // 100, rng)
    return profile


@pytest.fixture
def regimes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    head = _regime(tmp_path, "head", {"speed_max": 1.5, **HEADWIND_BOXES},
                   {"lstm": [60, 70, 80], "gtrxl": [80, 84, 88], "flow-gtrxl": [90, 92, 94]},
                   {"zermelo": 20, "straight": 50})
    tail = _regime(tmp_path, "tail", {"speed_max": 2.0},
                   {"lstm": [96, 98, 100], "gtrxl": [97, 98, 99], "flow-gtrxl": [98, 99, 100]},
                   {"zermelo": 86, "straight": 67}, transfer={"to-head": head})
    return {"tail": tail, "head": head, "dir": tmp_path}


def test_the_wind_direction_is_read_from_the_boxes():
    assert wind_direction({"start_box": [[-1.8, -0.6]], "target_box": [[2.2, 4.6]]}) == "tailwind"
    assert wind_direction(HEADWIND_BOXES) == "headwind"


def test_a_regime_summary_has_the_rates_verdicts_spread_and_transfer(regimes):
    tail, head = regime_summary(regimes["tail"]), regime_summary(regimes["head"])
    assert (tail["regime"], tail["wind"], tail["speed_max"]) == ("tail", "tailwind", 2.0)
    assert (head["regime"], head["wind"], head["speed_max"]) == ("head", "headwind", 1.5)
    assert head["success"]["flow-gtrxl"]["mean"] == pytest.approx(92.0)
    assert head["learned_spread"] == pytest.approx(92.0 - 70.0)
    diffs = {(d["a"], d["b"]): d for d in head["differences"]}
    assert diffs[("flow-gtrxl", "gtrxl")]["difference"] == pytest.approx(8.0)
    assert diffs[("gtrxl", "lstm")]["difference"] == pytest.approx(14.0)
    assert diffs[("flow-gtrxl", "zermelo")]["verdict"].startswith("A above B")  # 92 % against 20 %
    assert set(diffs) == {("flow-gtrxl", "gtrxl"), ("gtrxl", "lstm"), ("lstm", "zermelo"), ("gtrxl", "zermelo"),
                          ("flow-gtrxl", "zermelo")}
    assert head["transfer"] == {}
    flown = tail["transfer"]["to-head"]["success"]
    assert flown["flow-gtrxl"]["mean"] == pytest.approx(69.0)  # 99 % at home, 30 points less zero-shot


def test_cli_writes_the_map_page_and_json(regimes):
    out = regimes["dir"] / "map"
    result = CliRunner().invoke(app, ["regimes", str(regimes["tail"]), str(regimes["head"]), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["regime_map.png", "regimes.json", "regimes.md"]
    data = json.loads((out / "regimes.json").read_text())
    assert [r["regime"] for r in data] == ["tail", "head"]
    page = (out / "regimes.md").read_text()
    assert "![regime map](regime_map.png)" in page and "| Flow-aware PPO+GTrXL | 99.0 [" in page
    assert "### head (headwind, V_max/U∞ = 1.5" in page and "to-head (zero-shot)" in page
    assert (out / "regime_map.png").stat().st_size > 10_000


def test_a_profile_without_results_is_a_one_line_error_and_writes_nothing(regimes, tmp_path):
    bare = smoke_yaml(tmp_path, paths={"results": str(tmp_path / "nothing")})
    out = tmp_path / "map2"
    result = CliRunner().invoke(app, ["regimes", str(regimes["tail"]), str(bare), "--out", str(out)])
    assert isinstance(result.exception, UrbannavError) and "has no eval/ tables" in str(result.exception)
    assert not out.exists() or not any(out.iterdir())
    result = CliRunner().invoke(app, ["regimes", str(tmp_path / "missing.yaml"), "--out", str(out)])
    assert isinstance(result.exception, UrbannavError) and "missing.yaml: no such profile file" in str(result.exception)


def test_the_flattening_rule_reads_the_last_two_fifths_of_the_steps():
    from urbannav_cli.report.regimes import flattening

    steps = np.arange(1, 1001) * 1000.0
    rising = np.where(steps > 800_000, 0.9, np.where(steps > 600_000, 0.8, 0.5))  # +10 points in the last fifth
    flat = np.where(steps > 600_000, 0.95, 0.5)  # the same over the last two fifths
    out = flattening({"mlp": {0: {"global_step": steps, "success": rising}, 1: {"global_step": steps, "success": flat}}})
    assert out["mlp_s0"]["rise"] == pytest.approx(10.0) and not out["mlp_s0"]["flattened"]
    assert out["mlp_s1"] == {"rise": pytest.approx(0.0), "flattened": True}


def test_the_readme_block_is_rewritten_between_its_markers_only(regimes):
    readme = regimes["dir"] / "README.md"
    readme.write_text("# x\n\nbefore\n<!-- regimes:begin -->\nold\n<!-- regimes:end -->\nafter\n")
    out = regimes["dir"] / "map"
    result = CliRunner().invoke(app, ["regimes", str(regimes["tail"]), str(regimes["head"]), "--out", str(out),
                                      "--readme", str(readme)])
    assert result.exit_code == 0, result.output
    text = readme.read_text()
    header = "| method | tail: tailwind, V_max 2 | head: headwind, V_max 1.5 |"
    assert text.startswith("# x\n\nbefore\n<!-- regimes:begin -->\n" + header)
    assert text.endswith("<!-- regimes:end -->\nafter\n") and "old" not in text
    assert "| Flow-aware PPO+GTrXL | 99.0 [" in text
    bare = regimes["dir"] / "BARE.md"
    bare.write_text("no markers\n")
    out2 = regimes["dir"] / "map2"
    result = CliRunner().invoke(app, ["regimes", str(regimes["tail"]), "--out", str(out2), "--readme", str(bare)])
    assert isinstance(result.exception, UrbannavError) and "no <!-- regimes:begin -->" in str(result.exception)
    assert not out2.exists() and bare.read_text() == "no markers\n"


def test_the_budget_rule_doubles_a_budget_when_more_than_half_of_the_runs_still_rise():
    from urbannav_cli.report.regimes import budget_short

    def runs(rising: int, flat: int) -> dict:
        return {**{f"r{i}": {"rise": 5.0, "flattened": False} for i in range(rising)},
                **{f"f{i}": {"rise": 0.0, "flattened": True} for i in range(flat)}}
    assert budget_short(runs(12, 10)) and budget_short(runs(19, 3))
    assert not budget_short(runs(11, 11)) and not budget_short(runs(5, 17)) and not budget_short({})


def test_the_budget_cell_reads_the_runs_own_steps_and_the_rule():
    from urbannav_cli.report.regimes import _budget_cell

    rising = {"r": {"rise": 5.0, "flattened": False}}
    assert _budget_cell({"budget_steps": [999_424], "flattening": rising}) == "1 M (too short by the budget rule)"
    assert _budget_cell({"budget_steps": [999_424, 1_998_848], "flattening": {}}) == "1–2 M"
    assert _budget_cell({"budget_steps": [], "flattening": {}}) == "–"
