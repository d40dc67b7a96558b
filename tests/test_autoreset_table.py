"""docs/env.md's table of gymnasium vector wrappers against autoreset modes is what the installed
gymnasium does with UrbanFlowNavVec (docs/gen_autoreset_table.py measures it)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym

REPO = Path(__file__).resolve().parents[1]


def generator():
    spec = importlib.util.spec_from_file_location("gen_autoreset_table", REPO / "docs" / "gen_autoreset_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docs_env_autoreset_table_matches_the_installed_gymnasium():
    gen = generator()
    results = gen.measure()
    committed = gen.committed_table(gen.DOC.read_text())
    assert committed == gen.table(results), (
        f"docs/env.md's autoreset table is stale for gymnasium {gym.__version__}: "
        "run python docs/gen_autoreset_table.py")
    # the two facts the table exists for, stated directly
    assert results["NormalizeObservation"]["disabled"][0] is not None
    assert results["RecordEpisodeStatistics"]["same_step"][0] is None


def test_every_gymnasium_vector_wrapper_is_tabulated_or_named_as_left_out():
    gen = generator()
    tabulated = {name for name, _, _ in gen.WRAPPERS}
    assert not tabulated & set(gen.NOT_TABULATED)
    assert set(gym.wrappers.vector.__all__) == tabulated | set(gen.NOT_TABULATED)
