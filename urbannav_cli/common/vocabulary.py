"""The project's shared vocabulary: the network families (:class:`Arch`) and the episode outcomes
(:class:`Outcome`), and the tuples derived from them that the agents, the env, the evaluation, the
report and the workflow use. Each word is defined here once.

- :class:`Arch` is a :class:`~enum.StrEnum`: a member equals its string (``Arch.FLOW_GTRXL ==
  "flow-gtrxl"``), so it compares with the ``arch`` of a registry entry or a checkpoint as it is.
  The tuples below hold plain ``str`` values, which is what configs, checkpoints and tables store
  (``yaml.safe_dump`` refuses an enum member).
- :class:`Outcome` is an :class:`~enum.IntEnum` of the codes the env's numba kernels write
  (``urbannav_cli.env.kernels`` keeps plain int constants derived from it, ``SUCCESS =
  int(Outcome.SUCCESS)``, as numba needs), and its lower-case names are the ``outcome`` words and the
  rate columns of the evaluation and training tables.

Importing this module imports nothing else of the package (the Snakefile reads it).
"""

from __future__ import annotations

from enum import IntEnum, StrEnum


class Arch(StrEnum):
    """A network family: ``agents.variants.*.arch``, built by
    :func:`urbannav_cli.agents.networks.make_agent`."""

    LSTM = "lstm"
    GTRXL = "gtrxl"
    FLOW_GTRXL = "flow-gtrxl"
    MLP = "mlp"


# Every network family, in definition order: ("lstm", "gtrxl", "flow-gtrxl", "mlp").
ARCHS: tuple[str, ...] = tuple(a.value for a in Arch)
# The families with memory (the paper's three agents), in definition order: the references an ablation
# of the same family, or the memoryless MLP, is tested against (report/study.py).
MEMORY_ARCHS: tuple[str, ...] = tuple(a.value for a in Arch if a is not Arch.MLP)
# The paper's three agents in its ranking by success rate (Table 1: 97.6, 95.7, 86.7 %).
PAPER_RANKING: tuple[str, ...] = (Arch.FLOW_GTRXL.value, Arch.GTRXL.value, Arch.LSTM.value)


class Outcome(IntEnum):
    """How an episode stands: the code ``info["outcome"]`` and the env's kernels hold (0 while it runs)."""

    RUNNING = 0
    SUCCESS = 1  # reached the target (terminated)
    CRASH = 2  # inside a building or at the ground (terminated)
    OUT_OF_BOUNDS = 3  # left the domain (terminated)
    TIMEOUT = 4  # env.max_steps steps (truncated)
    CONFLICT = 5  # within env.airspace.separation of another UAV of its airspace (terminated; on_conflict: end)

    @property
    def word(self) -> str:
        """The outcome's name in the tables: ``"success"``, ``"out_of_bounds"``, ..."""
        return self.name.lower()


# The outcome words indexed by code: ("running", "success", "crash", "out_of_bounds", "timeout", "conflict").
OUTCOME_NAMES: tuple[str, ...] = tuple(o.word for o in Outcome)
# The code of each outcome word (the inverse of OUTCOME_NAMES).
OUTCOME_CODES: dict[str, int] = {o.word: int(o) for o in Outcome}
# The outcomes only a shared airspace has (env.airspace.n_uavs > 1): a UAV alone never ends so.
AIRSPACE_OUTCOMES: tuple[Outcome, ...] = (Outcome.CONFLICT,)
# The outcomes an episode of one UAV alone ends with, in code order.
ENDED_OUTCOMES: tuple[Outcome, ...] = tuple(o for o in Outcome if o is not Outcome.RUNNING and o not in AIRSPACE_OUTCOMES)
# Their words: the 0/1 columns of an evaluation table and the rate columns of the report (%):
# ("success", "crash", "out_of_bounds", "timeout"). A table of shared-airspace episodes adds
# AIRSPACE_RATE_COLUMNS (the conflict column).
RATE_COLUMNS: tuple[str, ...] = tuple(o.word for o in ENDED_OUTCOMES)
# The rate columns of shared-airspace episodes: ("success", "crash", "out_of_bounds", "timeout", "conflict").
AIRSPACE_RATE_COLUMNS: tuple[str, ...] = RATE_COLUMNS + tuple(o.word for o in AIRSPACE_OUTCOMES)
# The failures of one UAV alone: ("crash", "out_of_bounds", "timeout").
FAILURE_COLUMNS: tuple[str, ...] = tuple(o.word for o in ENDED_OUTCOMES if o is not Outcome.SUCCESS)
