"""The shared vocabulary (urbannav_cli/common/vocabulary.py): the words every table, checkpoint and
profile already holds, and the places that used to spell them out now reading them from there."""

from __future__ import annotations

import yaml

from urbannav_cli.common import vocabulary as V
from urbannav_cli.common.config import _schema
from urbannav_cli.common.vocabulary import Arch, Outcome


def test_words_are_the_stored_ones():
    """The strings and codes the committed results, checkpoints and profiles hold: changing any of them
    invalidates those files."""
    assert V.ARCHS == ("lstm", "gtrxl", "flow-gtrxl", "mlp")
    assert V.MEMORY_ARCHS == ("lstm", "gtrxl", "flow-gtrxl")
    assert V.PAPER_RANKING == ("flow-gtrxl", "gtrxl", "lstm")
    # conflict (5) came with the shared airspace (env.airspace): appended, so no stored code moved, and
    # kept out of the single-UAV columns the committed tables hold
    assert V.OUTCOME_NAMES == ("running", "success", "crash", "out_of_bounds", "timeout", "conflict")
    assert V.RATE_COLUMNS == ("success", "crash", "out_of_bounds", "timeout")
    assert V.AIRSPACE_RATE_COLUMNS == ("success", "crash", "out_of_bounds", "timeout", "conflict")
    assert V.FAILURE_COLUMNS == ("crash", "out_of_bounds", "timeout")
    assert [int(o) for o in Outcome] == [0, 1, 2, 3, 4, 5]
    assert all(V.OUTCOME_NAMES[code] == name and V.OUTCOME_CODES[name] == code for name, code in V.OUTCOME_CODES.items())
    assert Arch.FLOW_GTRXL == "flow-gtrxl" and Outcome.TIMEOUT.word == "timeout"


def test_derived_tuples_hold_plain_values():
    """Configs and tables get plain str and int, never enum members (yaml.safe_dump refuses those)."""
    for words in (V.ARCHS, V.MEMORY_ARCHS, V.PAPER_RANKING, V.OUTCOME_NAMES, V.RATE_COLUMNS, V.AIRSPACE_RATE_COLUMNS,
                  V.FAILURE_COLUMNS):
        assert all(type(w) is str for w in words)
    assert all(type(c) is int for c in V.OUTCOME_CODES.values())
    yaml.safe_dump({"archs": list(V.ARCHS), "codes": V.OUTCOME_CODES})


def test_every_copy_reads_the_vocabulary():
    """The kernels' int codes, the schema's arch enum and the modules that had their own tuples."""
    from urbannav_cli.agents import networks
    from urbannav_cli.agents import variants as agent_variants
    from urbannav_cli.env import OUTCOME_NAMES
    from urbannav_cli.env import kernels as K
    from urbannav_cli.evaluate import runner
    from urbannav_cli.report import document, metrics

    from urbannav_cli.env import airspace_kernels as AK

    codes = (K.RUNNING, K.SUCCESS, K.CRASH, K.OUT_OF_BOUNDS, K.TIMEOUT, AK.CONFLICT)
    assert codes == tuple(Outcome) and all(type(c) is int for c in codes)  # numba freezes plain ints
    arch_enum = _schema()["properties"]["agents"]["properties"]["variants"]["additionalProperties"]["properties"]["arch"]
    assert tuple(arch_enum["enum"]) == V.ARCHS
    assert networks.ARCHS is V.ARCHS and agent_variants.ARCHS is V.ARCHS and OUTCOME_NAMES is V.OUTCOME_NAMES
    assert metrics.RATE_COLUMNS is V.RATE_COLUMNS and runner.COLUMNS[2:6] == V.RATE_COLUMNS
    assert document.AGENTS == V.PAPER_RANKING and document.PAPER_ORDER == (*V.PAPER_RANKING, "zermelo")
