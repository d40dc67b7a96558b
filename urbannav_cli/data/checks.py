"""Re-hash recorded outputs, walk lineage, and find stale stages."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from ..common.manifest import (BENCHMARK_DIR, VerifiedFiles, load_records, record_digest, resolve_record_path,
                               sha256_file)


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


SNAKEMAKE_TIMESTAMP = ".snakemake_timestamp"  # the file whose mtime Snakemake takes for a directory() output


def _record_directories(outputs: list[dict], root: Path) -> list[Path]:
    """The directories a record's outputs fill, where a Snakemake ``directory()`` output would be:
    each output file's parents up to the deepest folder holding all of them (that folder included;
    for one file, its folder). The record keeps files only, so a folder the record merely wrote
    into (``results/<profile>/eval``) is stamped too, which is harmless. Deepest first."""
    files = [resolve_record_path(f["path"], root) for f in outputs]
    if not files:
        return []
    common = Path(os.path.commonpath([str(f.parent) for f in files]))
    folders = {parent for f in files for parent in f.parents if parent == common or common in parent.parents}
    return sorted(folders, key=lambda p: len(p.parts), reverse=True)


def lineage_order(records: dict[str, dict], roots: dict[str, Path]) -> list[str]:
    """The keys of ``records`` (any profiles) with every record after the records that wrote its
    inputs (matched by resolved path); ties keep the given order."""
    producer: dict[Path, str] = {}
    for key, rec in records.items():
        for out in rec["outputs"]:
            producer[resolve_record_path(out["path"], roots[key]).resolve()] = key
    order: list[str] = []
    placed: set[str] = set()

    def place(key: str, visiting: frozenset[str]) -> None:
        if key in placed or key in visiting:
            return
        for item in records[key]["inputs"]:
            parent = producer.get(resolve_record_path(item["path"], roots[key]).resolve())
            if parent is not None and parent != key:
                place(parent, visiting | {key})
        placed.add(key)
        order.append(key)

    for key in records:
        place(key, frozenset())
    return order


def settle(profile_dirs: list[Path], apply: bool = True, step_s: float = 0.01) -> tuple[list[str], list[str], int]:
    """Give the outputs of every up-to-date record (:func:`status` "ok": its inputs and outputs
    still have their recorded hashes, and so have its upstream records') modification times in
    lineage order, so that Snakemake's time-stamp test agrees with the content test.

    After a fresh clone or a rebuild of a dataset, files get the times of the checkout or the
    rebuild, in no useful order, and Snakemake would rerun every stage whose inputs look newer than
    its outputs, even where the bytes are the ones recorded. Records are stamped in
    :func:`lineage_order`, each ``step_s`` seconds after the newest of now, the previous record's
    stamp and its own inputs (a file dated in the future included): each output file, the folders its
    record filled (:func:`_record_directories`) and a Snakemake ``.snakemake_timestamp`` in them.
    Stale records are left as they are, so Snakemake still reruns them and what depends on them.
    Snakemake also counts a job's benchmark file (:data:`BENCHMARK_DIR`, never committed, so
    absent in a fresh clone) among its outputs, and records do not name it: every benchmark file
    left from an earlier run in a settled profile is stamped after the last record. That is safe
    for a stale stage too: Snakemake compares a job's inputs with its oldest output, which a
    stale stage still has.
    ``apply`` False only reports. Returns (settled "profile/stage" names, stale ones, files stamped).
    """
    records: dict[str, dict] = {}
    roots: dict[str, Path] = {}
    fresh: dict[str, bool] = {}
    for d in profile_dirs:
        for stage, state in status(d).items():
            key = f"{d.name}/{stage}"
            fresh[key] = state == "ok"
        for stage, rec in load_records(d).items():
            records[f"{d.name}/{stage}"], roots[f"{d.name}/{stage}"] = rec, profile_root(d)
    settled, stale, stamped = [], [], 0
    now = last = time.time()
    for key in lineage_order(records, roots):
        if not fresh[key]:
            stale.append(key)
            continue
        settled.append(key)
        inputs = [resolve_record_path(f["path"], roots[key]) for f in records[key]["inputs"]]
        newest_input = max((p.stat().st_mtime for p in inputs if p.exists()), default=now)
        stamp = last = max(last, newest_input) + step_s
        outputs = records[key]["outputs"]
        paths = [resolve_record_path(f["path"], roots[key]) for f in outputs]
        for folder in _record_directories(outputs, roots[key]):
            marker = folder / SNAKEMAKE_TIMESTAMP
            paths += [marker, folder] if marker.exists() else [folder]
        stamped += _stamp(paths, stamp, apply)
    benchmarks = [path for d in profile_dirs
                  for path in sorted((profile_root(d) / BENCHMARK_DIR.format(profile=d.name)).glob("*"))]
    stamped += _stamp(benchmarks, last + step_s, apply)
    return settled, stale, stamped


def _stamp(paths: list[Path], stamp: float, apply: bool) -> int:
    """Set the mtime (and atime) of those of ``paths`` that exist to ``stamp`` (when ``apply``);
    returns how many exist. A file whose sha256 was known (:class:`VerifiedFiles`) stays known
    under its new times: only its times changed, so the next stage that reads it does not hash it
    again (a settle used to cost the first training of the paper-local profile 100 s of hashing
    its 16 GB of block files)."""
    existing = [path for path in paths if path.exists()]
    if apply:
        caches: dict[Path, VerifiedFiles] = {}
        kept: set[Path] = set()
        for path in existing:
            cache = caches.setdefault(path.parent, VerifiedFiles(path.parent)) if path.is_file() else None
            known = cache.known(path) if cache is not None else None
            os.utime(path, (stamp, stamp), follow_symlinks=False)
            if known is not None:
                cache.remember(path, known, save=False)
                kept.add(path.parent)
        for folder in kept:
            caches[folder].save()
    return len(existing)
