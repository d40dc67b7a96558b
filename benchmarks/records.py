"""The record a benchmark leaves beside what it prints, committed as data: ``results/benchmarks/<name>/<when>-<commit>.json``.

One JSON object per run: the benchmark's name, when (UTC) and where it ran (CPU model and count, load
average at its start and at its end), the git commit and the library versions, its arguments, its
full results, and its **headline**: the figures a reader compares, each with the reference it was
measured against in the same run and their ratio. ``docs/gen_benchmarks_page.py`` renders
``docs/benchmarks.md`` from these files (the latest record of each benchmark on top, every record
below it, newest first), and ``tests/test_benchmarks_page.py`` checks that the page and the records
agree. Runs add files, so the history is kept; ``--record PATH`` of a benchmark writes elsewhere (a
scratch run that should not enter the history).
"""

from __future__ import annotations

import datetime
import json
import os
import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path

from urbannav_cli.common.manifest import cpu_description, git_commit, library_versions

RECORDS = Path(__file__).resolve().parents[1] / "results" / "benchmarks"


@dataclass(frozen=True)
class Headline:
    """One figure of a benchmark and the reference it is compared with, measured in the same run.

    ``value`` and ``reference_value`` are in ``unit``. ``ratio`` says how many times better the figure
    is than its reference: value / reference_value when higher is better (a rate), reference_value /
    value when lower is better (a time, a memory size). Build it with :meth:`compare`, which computes it."""

    what: str
    value: float
    unit: str
    reference: str
    reference_value: float | None = None
    higher_is_better: bool = True
    ratio: float | None = None

    @classmethod
    def compare(cls, what: str, value: float, unit: str, reference: str, reference_value: float | None,
                higher_is_better: bool = True) -> "Headline":
        ratio = None
        if reference_value is not None and value:
            ratio = value / reference_value if higher_is_better else reference_value / value
        return cls(what, float(value), unit, reference, None if reference_value is None else float(reference_value),
                   higher_is_better, ratio)


def tree_is_dirty() -> bool | None:
    """Whether the working tree differs from its commit (None without git): a dirty run's figures
    belong to no commit exactly."""
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                             text=True, timeout=10, cwd=RECORDS.parent.parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(out.stdout.strip()) if out.returncode == 0 else None


def machine() -> dict:
    """CPU model, architecture, CPU count and load average now."""
    return {**cpu_description(), "cpus": os.cpu_count(), "loadavg": list(os.getloadavg())}


def write_record(name: str, args: dict, results: dict, started: dict, path: str | os.PathLike | None = None,
                 headline: list[Headline] | None = None) -> Path:
    """Write the record of benchmark ``name`` (``started``: :func:`machine` at its start) and return its path.

    Without ``path`` it goes to ``results/benchmarks/<name>/<UTC time>-<commit>.json``."""
    now = datetime.datetime.now(datetime.timezone.utc)
    commit = git_commit()
    if path is None:
        path = RECORDS / name / f"{now.strftime('%Y%m%dT%H%M%SZ')}-{(commit or 'nogit')[:7]}.json"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {"benchmark": name, "date": now.isoformat(timespec="seconds"), "machine": started,
              "loadavg_after": list(os.getloadavg()), "git_commit": commit, "git_dirty": tree_is_dirty(),
              "versions": library_versions(),
              "args": {k: v if isinstance(v, (int, float, bool, type(None))) else str(v) for k, v in args.items()},
              "headline": [asdict(h) for h in headline or []], "results": results}
    path.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    return path
