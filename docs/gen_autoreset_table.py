"""Which of gymnasium's vector wrappers (``gymnasium.wrappers.vector``) accept ``UrbanFlowNavVec`` in
each autoreset mode, measured on the installed gymnasium; writes the table into docs/env.md.

    python docs/gen_autoreset_table.py          # rewrite the table in docs/env.md
    python docs/gen_autoreset_table.py --check  # exit 1 if docs/env.md differs from what gymnasium does

"Accepted" means: the wrapper is constructed on ``UrbanFlowNavVec(2, cfg, autoreset=mode)`` (smoke
profile, analytic flow), then ``reset(seed=0)`` and enough random steps that every env ends an episode
(the time limit, ``env.max_steps``, bounds each one) run without an exception. Warnings raised meanwhile
that name the autoreset mode are listed (others, e.g. numpy's about a space's bounds, are not). It does
not check that the wrapper's output is right in that mode. tests/test_autoreset_table.py runs the same
measurement and fails when docs/env.md is stale.
"""

from __future__ import annotations

import re
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "env.md"
BEGIN, END = "<!-- autoreset-table:begin -->", "<!-- autoreset-table:end -->"
MODES = ("next_step", "same_step", "disabled")
V = gym.wrappers.vector

# Every wrapper in gymnasium.wrappers.vector.__all__ that this env's spaces admit: (name, observation
# mode of the env, how to build it). The arguments are the plainest ones the wrapper takes.
WRAPPERS: list[tuple[str, str, Callable]] = [
    ("RecordEpisodeStatistics", "flat", lambda e, _: V.RecordEpisodeStatistics(e)),
    ("DictInfoToList", "flat", lambda e, _: V.DictInfoToList(e)),
    ("NormalizeObservation", "flat", lambda e, _: V.NormalizeObservation(e)),
    ("NormalizeReward", "flat", lambda e, _: V.NormalizeReward(e, gamma=0.99)),
    ("TransformObservation", "flat", lambda e, _: V.TransformObservation(e, lambda o: np.clip(o, -10, 10))),
    ("VectorizeTransformObservation", "flat",
     lambda e, _: V.VectorizeTransformObservation(e, gym.wrappers.DtypeObservation, dtype=np.float64)),
    ("DtypeObservation", "flat", lambda e, _: V.DtypeObservation(e, np.float64)),
    ("RescaleObservation", "flat", lambda e, _: V.RescaleObservation(e, np.float32(-1), np.float32(1))),
    ("ReshapeObservation", "flat", lambda e, _: V.ReshapeObservation(e, (53, 1))),
    ("FlattenObservation", "dict", lambda e, _: V.FlattenObservation(e)),
    ("FilterObservation", "dict", lambda e, _: V.FilterObservation(e, ["main_obs"])),
    ("TransformAction", "flat", lambda e, _: V.TransformAction(e, lambda a: a)),
    ("VectorizeTransformAction", "flat", lambda e, _: V.VectorizeTransformAction(e, gym.wrappers.ClipAction)),
    ("ClipAction", "flat", lambda e, _: V.ClipAction(e)),
    ("RescaleAction", "flat", lambda e, _: V.RescaleAction(e, np.float32(-1), np.float32(1))),
    ("TransformReward", "flat", lambda e, _: V.TransformReward(e, lambda r: np.clip(r, -10, 10))),
    ("VectorizeTransformReward", "flat",
     lambda e, _: V.VectorizeTransformReward(e, gym.wrappers.ClipReward, min_reward=-10.0, max_reward=10.0)),
    ("ClipReward", "flat", lambda e, _: V.ClipReward(e, -10.0, 10.0)),
    ("RecordVideo", "flat",  # a 3-frame clip of env 0 (rendering is ~0.5 s a frame)
     lambda e, folder: V.RecordVideo(e, video_folder=folder, record_first_only=True, video_length=3,
                                     step_trigger=lambda step: step == 0)),
    ("HumanRendering", "flat", lambda e, _: V.HumanRendering(e)),
]
RENDER_MODES = {"RecordVideo": "rgb_array", "HumanRendering": "rgb_array"}
"""Wrappers that need a rendering env: the env is built with this ``render_mode``."""
# The rest of gymnasium.wrappers.vector.__all__, and why it is not in the table.
NOT_TABULATED = {
    "GrayscaleObservation": "image observations only",
    "ResizeObservation": "image observations only",
    "ArrayConversion": "array-API conversion (needs the array_api_compat extra)",
    "NumpyToTorch": "array-API conversion (needs the array_api_compat extra)",
    "JaxToNumpy": "needs jax",
    "JaxToTorch": "needs jax",
}


def _clean(message: str) -> str:
    """One line, without memory addresses or the env's repr (they differ from run to run)."""
    message = re.sub(r"\x1b\[[0-9;]*m", "", str(message))  # gymnasium's logger colours its warnings
    message = re.sub(r"<[^<>]*UrbanFlowNavVec[^<>]*>", "<env>", message)
    message = re.sub(r" at 0x[0-9a-f]+", "", message)
    return " ".join(message.split())


def try_wrapper(build: Callable, obs_mode: str, mode: str, cfg: dict, folder: str,
                render_mode: str | None = None) -> tuple[str | None, list[str]]:
    """(error or None, warnings) for one wrapper on one autoreset mode: construct, reset, step."""
    from urbannav_cli.env import UrbanFlowNavVec

    env = UrbanFlowNavVec(2, cfg, obs_mode=obs_mode, autoreset=mode, parallel=False, render_mode=render_mode)
    stage = "construction"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            wrapped = build(env, folder)
            stage = "reset"
            wrapped.reset(seed=0)
            wrapped.action_space.seed(0)
            stage = "step"
            for _ in range(int(cfg["env"]["max_steps"]) + 2):
                wrapped.step(wrapped.action_space.sample())
            error = None
        except Exception as exc:  # noqa: BLE001 - the table reports whatever the wrapper raises
            error = f"{stage}: {type(exc).__name__}: {_clean(exc)}"
    found = [f"{w.category.__name__}: {_clean(w.message)}" for w in caught if "autoreset" in str(w.message).lower()]
    return error, list(dict.fromkeys(found))


def measure(cfg: dict | None = None) -> dict[str, dict[str, tuple[str | None, list[str]]]]:
    """{wrapper: {mode: (error or None, warnings)}} on the installed gymnasium."""
    from urbannav_cli.common.config import load_config

    cfg = load_config(REPO / "config" / "smoke.yaml") if cfg is None else cfg
    with tempfile.TemporaryDirectory() as folder:
        return {name: {mode: try_wrapper(build, obs_mode, mode, cfg, folder, RENDER_MODES.get(name)) for mode in MODES}
                for name, obs_mode, build in WRAPPERS}


def table(results: dict) -> str:
    """The markdown table with numbered notes for errors and warnings (same text → same number)."""
    notes: list[str] = []

    def note(text: str) -> int:
        if text not in notes:
            notes.append(text)
        return notes.index(text) + 1

    obs_modes = {name: obs_mode for name, obs_mode, _ in WRAPPERS}
    lines = ["| `gymnasium.wrappers.vector.` | obs | " + " | ".join(f"`{m}`" for m in MODES) + " |",
             "|---|---|" + "---|" * len(MODES)]
    for name, by_mode in results.items():
        cells = []
        for mode in MODES:
            error, warned = by_mode[mode]
            cell = "**rejected**" if error else "accepted"
            refs = ([note(error)] if error else []) + [note(w) for w in warned]
            cells.append(cell + (" [" + ", ".join(str(r) for r in refs) + "]" if refs else ""))
        lines.append(f"| `{name}` | {obs_modes[name]} | " + " | ".join(cells) + " |")
    lines.append("")
    lines += [f"{i}. {text}" for i, text in enumerate(notes, 1)]
    lines.append("")
    lines.append("Not tabulated: " + "; ".join(f"`{k}` ({v})" for k, v in NOT_TABULATED.items()) + ".")
    return "\n".join(lines)


def block(results: dict) -> str:
    return (f"{BEGIN}\n<!-- generated by docs/gen_autoreset_table.py on gymnasium {gym.__version__}; "
            f"tests/test_autoreset_table.py checks it -->\n{table(results)}\n{END}")


def committed_table(text: str) -> str:
    """The table part of docs/env.md's generated block (without the version line)."""
    inner = text.split(BEGIN, 1)[1].split(END, 1)[0]
    return "\n".join(line for line in inner.strip().splitlines() if not line.startswith("<!-- generated"))


def main(argv: list[str]) -> int:
    results = measure()
    text = DOC.read_text()
    if "--check" in argv:
        if committed_table(text) != table(results):
            print(f"{DOC} is stale for gymnasium {gym.__version__}: run python docs/gen_autoreset_table.py")
            return 1
        return 0
    head, rest = text.split(BEGIN, 1)
    DOC.write_text(head + block(results) + rest.split(END, 1)[1])
    print(f"wrote the autoreset table for gymnasium {gym.__version__} into {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
