"""The three PPO agents (PPO+LSTM, PPO+GTrXL, flow-aware PPO+GTrXL) and their shared PPO core.

Public API: :func:`load_policy` / :class:`Policy` for evaluation, :func:`train` for training,
:func:`make_agent` for the networks.
"""

from .networks import VARIANTS, make_agent
from .policy import Policy, load_policy

__all__ = ["VARIANTS", "Policy", "load_policy", "make_agent", "train"]


def train(*args, **kwargs):
    """See :func:`urbannav_cli.agents.train.train` (imported lazily: it pulls in the env)."""
    from .train import train as _train

    return _train(*args, **kwargs)
