"""Re-hash recorded outputs, walk lineage, and find stale stages."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..common.manifest import load_records, record_digest, resolve_record_path, sha256_file


@dataclass
class FileProblem:
    stage: str
    path: str
    problem: str  # "missing" | "changed (sha256 ...)"

    def line(self) -> str:
        return f"{self.stage}: {self.path}: {self.problem}"


def profile_root(profile_dir: Path) -> Path:
    """Project root of ``<root>/<manifest>/<profile>``: the directory record paths are relative to."""
    return Path(profile_dir).resolve().parent.parent


def temporary_outputs(records: dict[str, dict]) -> frozenset[str]:
    """Recorded paths of outputs meant to be deleted once used: those of records whose params say
    ``"temporary": true`` (``convert`` with ``grid.temporary``, a Snakemake temp() grid)."""
    return frozenset(f["path"] for rec in records.values() if rec.get("params", {}).get("temporary") is True
                     for f in rec["outputs"])


def check_files(stage: str, files: list[dict], root: Path, temporary: frozenset[str] = frozenset()) -> list[FileProblem]:
    """Missing or changed files among a record's ``files`` (paths relative to ``root``); a missing
    file among ``temporary`` (:func:`temporary_outputs`) was removed by design and is no problem."""
    problems = []
    for f in files:
        p = resolve_record_path(f["path"], root)
        if not p.exists():
            if f["path"] not in temporary:
                problems.append(FileProblem(stage, f["path"], "missing (removed after it was written)"))
        elif p.stat().st_size != f["size"] or sha256_file(p) != f["sha256"]:
            problems.append(FileProblem(stage, f["path"], "changed after it was written (sha256 differs)"))
    return problems


def verify(profile_dir: Path) -> tuple[int, list[FileProblem]]:
    """Re-hash every recorded output; return (files checked, problems)."""
    records = load_records(profile_dir)
    problems: list[FileProblem] = []
    n = 0
    root = profile_root(profile_dir)
    temporary = temporary_outputs(records)
    for stage, rec in records.items():
        n += len(rec["outputs"])
        problems += check_files(stage, rec["outputs"], root, temporary)
    return n, problems


def lineage(profile_dirs: list[Path], target: Path) -> list[dict]:
    """Records behind ``target`` (a file or directory), newest first, following input_records."""
    target = target.resolve()
    all_records: dict[str, dict] = {}
    roots: dict[str, Path] = {}
    for d in profile_dirs:
        for stage, rec in load_records(d).items():
            all_records[record_digest(rec)] = rec
            roots[record_digest(rec)] = profile_root(d)
    start = None
    for key, rec in all_records.items():
        for out in rec["outputs"]:
            p = resolve_record_path(out["path"], roots[key]).resolve()
            if p == target or target in p.parents:
                start = rec
                break
        if start:
            break
    if start is None:
        return []
    chain, queue, seen = [], [start], set()
    while queue:
        rec = queue.pop(0)
        key = record_digest(rec)
        if key in seen:
            continue
        seen.add(key)
        chain.append(rec)
        for parent in rec.get("input_records", []):
            if parent["record_sha256"] in all_records:
                queue.append(all_records[parent["record_sha256"]])
            else:
                chain.append({"stage": parent["stage"], "missing_record": parent["record_sha256"]})
    return chain


def status(profile_dir: Path) -> dict[str, str]:
    """Per stage: "ok", or why it is stale (inputs changed, outputs changed, upstream stale)."""
    records = load_records(profile_dir)
    root = profile_root(profile_dir)
    digests = {record_digest(r): s for s, r in records.items()}
    temporary = temporary_outputs(records)
    state: dict[str, str] = {}

    def resolve(stage: str) -> str:
        if stage in state:
            return state[stage]
        state[stage] = "ok"  # guard against cycles
        rec = records[stage]
        reasons = []
        if check_files(stage, rec["inputs"], root, temporary):
            reasons.append("inputs changed since it ran")
        if check_files(stage, rec["outputs"], root, temporary):
            reasons.append("outputs changed or missing")
        for parent in rec.get("input_records", []):
            pstage = digests.get(parent["record_sha256"])
            if pstage is None:
                reasons.append(f"upstream {parent['stage']} was re-run")
            elif resolve(pstage) != "ok":
                reasons.append(f"upstream {pstage} is stale")
        state[stage] = "ok" if not reasons else "stale: " + "; ".join(reasons)
        return state[stage]

    for s in records:
        resolve(s)
    return state
