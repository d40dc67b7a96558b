"""The record a benchmark leaves beside what it prints: ``benchmarks/out/<name>.json`` (git-ignored).

One JSON object: the benchmark's name, its arguments and results, when and where it ran (UTC time,
CPU model and count, load average before and after), the git commit and the library versions, so a
number quoted in the README can be traced to its run. Each run replaces the file; ``--record PATH``
of a benchmark writes elsewhere.
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

from urbannav_cli.common.manifest import cpu_description, git_commit, library_versions

OUT = Path(__file__).resolve().parent / "out"


def machine() -> dict:
    """CPU model, architecture, CPU count and load average now."""
    return {**cpu_description(), "cpus": os.cpu_count(), "loadavg": list(os.getloadavg())}


def write_record(name: str, args: dict, results: dict, started: dict, path: str | os.PathLike | None = None) -> Path:
    """Write the record of benchmark ``name`` (``started``: :func:`machine` at its start) and return its path."""
    path = Path(path) if path else OUT / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {"benchmark": name, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "machine": started, "loadavg_after": list(os.getloadavg()), "git_commit": git_commit(),
              "versions": library_versions(), "args": args, "results": results}
    path.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    return path
