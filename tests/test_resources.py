"""The workflow's per-rule resources (urbannav_cli/resources.py), which workflow/rules/*.smk read.

The planned numbers are pinned to what the formulas gave while they lived in workflow/rules/common.smk
(computed there before they moved, for the committed profiles): moving them changed no request."""

from __future__ import annotations

from pathlib import Path

import pytest

from urbannav_cli.common.config import deep_merge, load_config
from urbannav_cli.common.sizes import dense_split_mb, fits_dense
from urbannav_cli.resources import (RULES, block_snapshot_mb, convert_mb_per_rank, flow_mb, resources_for, train_gpus,
                                    train_priority)

REPO = Path(__file__).resolve().parents[1]

# (mem_mb, runtime minutes) per rule, and convert's MB per rank, from the common.smk formulas of f71f4b6
# (a dry run of the smoke and default profiles printed the same; paper puts its train split on the pool)
OLD = {
    "config": {"simulate": (4000, 60), "convert": (1588, 16), "decompose": (1514, 18), "index": (2000, 16),
               "train": (4443, 64), "zermelo": (2871, 47), "evaluate_agent": (2871, 29), "influence_agent": (3415, 87),
               "influence": (3415, 116), "report": (2000, 20), "evaluate_zero_shot": (4000, 60), "per_rank": 794},
    "smoke": {"simulate": (4000, 60), "convert": (1538, 16), "decompose": (1501, 16), "index": (2000, 16),
              "train": (3900, 31), "zermelo": (2600, 31), "evaluate_agent": (2600, 21), "influence_agent": (2601, 63),
              "influence": (2601, 84), "report": (2000, 20), "evaluate_zero_shot": (4000, 60), "per_rank": 769},
    "paper": {"simulate": (4000, 60), "convert": (96096, 17), "decompose": (2526, 187), "index": (2000, 28),
              "train": (6562, 697), "zermelo": (25845, 47), "evaluate_agent": (25845, 29), "influence_agent": (7813, 87),
              "influence": (7813, 116), "report": (2000, 20), "evaluate_zero_shot": (4000, 60), "per_rank": 3003},
}
SAME_AS = {"zermelo_model": "zermelo", "evaluate_zermelo": "evaluate_agent", "evaluate_straight": "evaluate_agent"}
AIRSPACE_RULES = ("zermelo_airspace", "evaluate_airspace")  # added after the move (tested below)


@pytest.mark.parametrize("profile", sorted(OLD))
def test_resources_are_the_old_formulas(profile):
    cfg = load_config(REPO / "config" / f"{profile}.yaml")
    old = OLD[profile]
    assert set(RULES) == set(old) - {"per_rank"} | set(SAME_AS) | set(AIRSPACE_RULES)
    for rule in set(RULES) - set(AIRSPACE_RULES):
        got = resources_for(cfg, rule)
        assert tuple(got) == old[SAME_AS.get(rule, rule)], rule
        assert type(got.mem_mb) is int and type(got.runtime) is int
    assert convert_mb_per_rank(cfg) == old["per_rank"]
    assert train_gpus(cfg) == 0


def test_the_evaluation_against_n_asks_for_its_uav_episodes():
    """The evaluation's memory; per UAV-episode (100 airspaces x (1 + 2 + 4 + 8) = 1500 by default) the
    single-UAV minutes: 0.5 s to evaluate, 1 s to plan."""
    cfg = load_config(REPO / "config" / "multi.yaml")
    assert tuple(resources_for(cfg, "evaluate_airspace")) == (2871, 20 + 13)
    assert tuple(resources_for(cfg, "zermelo_airspace")) == (2871, 20 + 25)
    more = deep_merge(cfg, {"evaluate": {"airspace": {"n_airspaces": 400}}})
    assert resources_for(more, "evaluate_airspace").runtime == 20 + 50


def test_flow_memory_follows_make_flows_rule():
    """Dense while ``copies`` splits fit flow.dense_max_mb (equality included), else the pool, plus four
    steady snapshots of blocks for a consumer of several copies."""
    cfg = load_config(REPO / "config" / "smoke.yaml")
    lo, hi = cfg["snapshots"]["test"]
    dense = dense_split_mb(hi - lo, cfg["grid"]["shape"])
    assert dense == (hi - lo) * cfg["grid"]["shape"][0] * cfg["grid"]["shape"][1] * cfg["grid"]["shape"][2] * 12 / 2**20
    at_limit = deep_merge(cfg, {"flow": {"dense_max_mb": 3 * dense, "pool_mb": 100}})
    assert fits_dense(at_limit, dense, 3) and flow_mb(at_limit, "test", 3) == int(3 * dense)
    below = deep_merge(cfg, {"flow": {"dense_max_mb": 3 * dense - 1e-3, "pool_mb": 100}})
    assert not fits_dense(below, dense, 3) and fits_dense(below, dense, 2)
    assert flow_mb(below, "test", 3) == int(100 + 4 * block_snapshot_mb(cfg))
    assert flow_mb(below, "test", 1) == int(dense)
    pool = deep_merge(cfg, {"flow": {"dense_max_mb": 0, "pool_mb": 100}})
    assert flow_mb(pool, "test") == 100


def test_unknown_rule_and_priorities():
    cfg = load_config(REPO / "config" / "config.yaml")
    with pytest.raises(KeyError, match="no resources for rule 'nope'"):
        resources_for(cfg, "nope")
    # longest trainings first: flow-gtrxl, gtrxl, lstm (the mlp of a study profile last)
    assert [train_priority(cfg, v) for v in ("flow-gtrxl", "gtrxl", "lstm")] == [4, 3, 2]
    study = load_config(REPO / "config" / "study.yaml")
    arch_of = {v: e["arch"] for v, e in study["agents"]["variants"].items()}
    assert {train_priority(study, v) for v, a in arch_of.items() if a == "mlp"} <= {1}
    assert train_gpus(deep_merge(cfg, {"agents": {"device": "cuda"}})) == 1
