"""docs/env.md's table of gymnasium vector wrappers against autoreset modes is what the installed
gymnasium does with UrbanFlowNavVec (docs/gen_autoreset_table.py measures it)."""

from __future__ import annotations

import gymnasium as gym
import pytest


@pytest.fixture
def gen(repo_script):
    return repo_script("docs/gen_autoreset_table.py")


def test_docs_env_autoreset_table_matches_the_installed_gymnasium(gen):
    results = gen.measure()
    committed = gen.committed_table(gen.DOC.read_text())
    assert committed == gen.table(results), (
        f"docs/env.md's autoreset table is stale for gymnasium {gym.__version__}: "
        "run python docs/gen_autoreset_table.py")
    # the two facts the table exists for, stated directly
    assert results["NormalizeObservation"]["disabled"][0] is not None
    assert results["RecordEpisodeStatistics"]["same_step"][0] is None


def test_every_gymnasium_vector_wrapper_is_tabulated_or_named_as_left_out(gen):
    tabulated = {name for name, _, _ in gen.WRAPPERS}
    assert not tabulated & set(gen.NOT_TABULATED)
    assert set(gym.wrappers.vector.__all__) == tabulated | set(gen.NOT_TABULATED)
