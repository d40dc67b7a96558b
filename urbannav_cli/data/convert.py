"""``urbannav data convert-checkpoint``: rewrite pre-format-2 checkpoints in the format that loads
without running code (:mod:`urbannav_cli.agents.checkpoint`), in place, and keep the manifest true.

The tensors, arrays and values stay the same bits; only the file's bytes change. So every manifest
record that names the file with its old sha256 and size gets the new ones (an output entry also
keeps the old hash as ``converted_from_sha256``), and every record whose ``input_records`` cite a
record changed that way cites its new digest, transitively, so ``urbannav data verify``/``status``
still find the lineage intact. The files keep their modification times, and their folders too, so
Snakemake's time-stamp test sees nothing new to rerun.

The conversion unpickles the old file: only for files one trusts. Everything that can fail is
checked before anything is written; an interrupted conversion run again completes (a record already
naming the converted bytes is accepted).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from pathlib import Path

from ..common.atomic import clean_stale, tmp_sibling
from ..common.errors import fail
from ..common.manifest import (VerifiedFiles, load_records, project_root, record_digest, resolve_record_path,
                               save_record, sha256_file)


def file_entry(path: Path) -> dict:
    return {"sha256": sha256_file(path), "size": path.stat().st_size}


@dataclass
class Records:
    """Every record under a manifest root, keyed by record file, with the digests they had when read."""

    root: Path
    records: dict[Path, dict] = field(default_factory=dict)
    digests: dict[Path, set[str]] = field(default_factory=dict)  # every digest a record has had
    changed: set[Path] = field(default_factory=set)
    by_path: dict[Path, list] | None = None  # resolved path -> entries naming it (built on first use)

    @classmethod
    def read(cls, manifest: Path | None) -> "Records":
        if manifest is None or not Path(manifest).is_dir():
            return cls(Path.cwd())
        out = cls(project_root(manifest))
        for profile_dir in sorted(p for p in Path(manifest).iterdir() if p.is_dir()):
            for stage, record in load_records(profile_dir).items():
                key = profile_dir / f"{stage}.json"
                out.records[key], out.digests[key] = record, {record_digest(record)}
        return out

    def entries(self, path: Path) -> list[tuple[Path, str, dict]]:
        """``(record file, list name, entry)`` for every entry naming ``path`` (resolved)."""
        if self.by_path is None:
            self.by_path = {}
            for key, record in self.records.items():
                for kind in ("outputs", "inputs"):
                    for entry in record.get(kind) or []:
                        where = Path(os.path.normpath(resolve_record_path(entry["path"], self.root)))
                        self.by_path.setdefault(where, []).append((key, kind, entry))
        return self.by_path.get(path.resolve(), [])

    def check(self, path: Path, old: dict, new: dict) -> None:
        """Refuse to convert a file whose producing record holds neither its current bytes nor the
        converted ones: it changed after it was written, and converting would hide that."""
        for key, kind, entry in self.entries(path):
            if kind == "outputs" and not (_same(entry, old) or _same(entry, new)):
                fail(f"{path}: sha256 differs from the {key.stem} record {key} (the file changed after "
                     f"it was written); not converted")

    def rehash(self, path: Path, old: dict, new: dict) -> None:
        """Give the entries naming ``path`` with ``old`` its ``new`` hash and size."""
        for key, kind, entry in self.entries(path):
            if _same(entry, old):
                entry.update(new)
                if kind == "outputs":
                    entry["converted_from_sha256"] = old["sha256"]
                self.changed.add(key)

    def relink(self) -> None:
        """Point ``input_records`` at the new digests of changed records until nothing changes."""
        while True:
            for key in self.changed:
                self.digests[key].add(record_digest(self.records[key]))
            current = {digest: record_digest(self.records[key]) for key in self.changed
                       for digest in self.digests[key]}
            moved = False
            for key, record in self.records.items():
                for parent in record.get("input_records") or []:
                    target = current.get(parent["record_sha256"])
                    if target is not None and target != parent["record_sha256"]:
                        parent["record_sha256"] = target
                        self.changed.add(key)
                        moved = True
            if not moved:
                return

    def write(self) -> list[Path]:
        """Write the changed records (:func:`urbannav_cli.common.manifest.save_record`)."""
        for key in sorted(self.changed):
            save_record(key, self.records[key])
        return sorted(self.changed)


def _same(entry: dict, expected: dict) -> bool:
    return entry.get("sha256") == expected["sha256"] and int(entry.get("size", -1)) == expected["size"]


@dataclass
class Pending:
    path: Path
    encoded: dict
    old: dict
    times: dict[Path, tuple[int, int]]  # the file and its folder: (atime, mtime) in ns before any write
    tmp: Path | None = None
    new: dict | None = None


def _times(*paths: Path) -> dict[Path, tuple[int, int]]:
    return {p: (p.stat().st_atime_ns, p.stat().st_mtime_ns) for p in paths}


def convert_checkpoints(paths: list[Path], manifest: Path | None) -> tuple[list[tuple[Path, dict, dict]], list[Path],
                                                                           list[Path]]:
    """Convert every checkpoint of ``paths`` (files, or folders searched for ``*.pt``) that is in the old
    format; returns ((path, old entry, new entry) converted, paths already in format 2, records rewritten)."""
    from ..agents.checkpoint import old_checkpoint, save_encoded

    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(q for q in p.rglob("*.pt") if not q.name.startswith("."))
        elif p.is_file():
            files.append(p)
        else:
            fail(f"{p}: checkpoint not found")
    if not files:
        fail(f"{', '.join(map(str, paths))}: no *.pt checkpoints")
    records = Records.read(manifest)
    pending, current = [], []
    for path in dict.fromkeys(files):  # phase 1, nothing written: read, encode, note hashes and times
        encoded = old_checkpoint(path)
        if encoded is None:
            current.append(path)
        else:
            pending.append(Pending(path, encoded, file_entry(path), _times(path, path.parent)))
    try:
        for item in pending:  # phase 2: the new bytes, beside the old file
            clean_stale(item.path)
            item.tmp = tmp_sibling(item.path)
            save_encoded(item.encoded, item.tmp)
            item.new = file_entry(item.tmp)
        for item in pending:
            records.check(item.path, item.old, item.new)
        for item in pending:  # phase 3: the records, then the files
            records.rehash(item.path, item.old, item.new)
        records.relink()
        written = records.write()
        for item in pending:
            os.utime(item.tmp, ns=item.times[item.path])
            os.replace(item.tmp, item.path)
            os.utime(item.path.parent, ns=item.times[item.path.parent])
            cache = VerifiedFiles(item.path.parent)
            cache.remember(item.path, item.new["sha256"])
    finally:
        for item in pending:
            if item.tmp is not None:
                with contextlib.suppress(FileNotFoundError):
                    item.tmp.unlink()
    return [(item.path, item.old, item.new) for item in pending], current, written
