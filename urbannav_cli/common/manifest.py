"""Data-versioning records, one per stage output (docs/architecture.md, "Data versioning").

``data_manifest/<profile>/<stage>.json`` holds: its ``format_version`` (:data:`RECORD_VERSION`; older
records are read through :func:`migrate`), the stage name, the resolved parameters, the package
version and git commit, sha256 + size of every input and output file, the records of the inputs
(found by hash among the profile's other records), and library versions.

Paths in a record are relative to the **project root**, the directory that holds the manifest
root (``data_manifest/..``), so the records read the same from any working directory; a file
outside the project root is recorded by its absolute path. :func:`verify_inputs` checks the files
a stage is about to read against the records of the stages that wrote them.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Iterable

from .. import __version__
from .atomic import atomic_file
from .errors import fail
from .formats import format_version
from .progress import console

# 3: the version under the name every artifact uses, format_version. Before (version 0 when neither is there):
# record_version 2: paths relative to the project root; 1: relative to the writer's working directory.
RECORD_VERSION = 3
# Where the workflow writes each job's Snakemake benchmark (workflow/rules/common.smk's BENCH), relative to
# the project root. Snakemake counts a benchmark among its job's outputs in its time-stamp test.
BENCHMARK_DIR = "logs/{profile}/bench"
HASH_LIMIT = 64 << 20  # bytes: verify_inputs re-hashes inputs up to this size and checks the size of larger ones


def manifest_root(cfg: dict | None = None) -> Path:
    """Directory that holds ``<profile>/<stage>.json`` records (``paths.manifest`` in the config)."""
    root = (cfg or {}).get("paths", {}).get("manifest") or os.environ.get("URBANNAV_MANIFEST", "data_manifest")
    return Path(root)


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def check_file(path: str | os.PathLike, expected: dict, against: str, hash_limit: int | None = None) -> None:
    """Fail unless ``path`` has the recorded ``expected["size"]`` and, when its size is at most
    ``hash_limit`` bytes (None: always), the recorded ``expected["sha256"]``. ``against`` names the
    record in the one-line error, e.g. ``"the convert record"``."""
    path = Path(path)
    if not path.is_file():
        fail(f"{path}: missing (listed in {against})")
    size = path.stat().st_size
    if size != int(expected["size"]):
        fail(f"{path}: size {size} bytes differs from {against} ({expected['size']} bytes)")
    if (hash_limit is None or size <= hash_limit) and sha256_file(path) != expected["sha256"]:
        fail(f"{path}: sha256 differs from {against} (the file changed after it was written)")


def verified_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/urbannav/verified`` (``~/.cache/urbannav/verified``): files already hashed."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "urbannav" / "verified"


class VerifiedFiles:
    """Files of one directory whose sha256 is known, keyed by what ``stat`` says (inode, size,
    mtime and ctime in ns: any write, even one that restores the mtime, changes the ctime), kept in
    :func:`verified_cache_dir`. A file is hashed once per change, not once per process: the stage
    that writes it remembers the hash it records (:func:`write_record`), so the next stage and
    every later training or evaluation run only stat it."""

    def __init__(self, directory: str | os.PathLike):
        key = hashlib.sha256(str(Path(directory).resolve()).encode()).hexdigest()[:24]
        self.path = verified_cache_dir() / f"{key}.json"
        try:
            self.entries = json.loads(self.path.read_text())
            if not isinstance(self.entries, dict):
                self.entries = {}
        except (OSError, ValueError):
            self.entries = {}

    @staticmethod
    def _stamp(path: Path) -> list:
        st = path.stat()
        return [st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns]

    def known(self, path: str | os.PathLike) -> str | None:
        """The sha256 of ``path`` when it is unchanged since it was last known, else None."""
        path = Path(path)
        entry = self.entries.get(path.name)
        if path.is_file() and isinstance(entry, list) and len(entry) == 5 and entry[:4] == self._stamp(path):
            return entry[4]
        return None

    def check(self, path: str | os.PathLike, expected: dict, against: str, hash_limit: int | None = None,
              save: bool = True) -> None:
        """:func:`check_file`, skipped when ``path`` is unchanged since its sha256 was last known."""
        path = Path(path)
        if self.known(path) == expected["sha256"]:
            return
        check_file(path, expected, against, hash_limit)
        if hash_limit is None or path.stat().st_size <= hash_limit:
            self.remember(path, expected["sha256"], save)

    def remember(self, path: Path, sha256: str, save: bool = True) -> None:
        """Note that ``path``, as it is now, has ``sha256``."""
        self.entries[Path(path).name] = [*self._stamp(Path(path)), sha256]
        if save:
            self.save()

    def save(self) -> None:
        try:
            with atomic_file(self.path) as tmp:
                tmp.write_text(json.dumps(self.entries))
        except OSError:  # a read-only home: the check still ran, it is just not remembered
            pass


def iter_files(paths: Iterable[str | os.PathLike]) -> list[Path]:
    """Expand files and directories into a sorted list of files (hidden temp files skipped)."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files.extend(sorted(q for q in p.rglob("*") if q.is_file() and not q.name.startswith(".")))
        elif p.exists():
            files.append(p)
    return files


def project_root(manifest: str | os.PathLike) -> Path:
    """The project root of a manifest root directory: its parent (absolute)."""
    return Path(manifest).resolve().parent


def record_path(path: str | os.PathLike, root: Path) -> str:
    """``path`` as stored in a record: relative to ``root`` when inside it, else absolute."""
    p = Path(path).resolve()
    try:
        return p.relative_to(root).as_posix()
    except ValueError:
        return str(p)


def resolve_record_path(stored: str, root: Path) -> Path:
    """The file a record's ``path`` entry names (relative entries are taken from ``root``)."""
    p = Path(stored)
    return p if p.is_absolute() else root / p


def describe_files(paths: Iterable[str | os.PathLike], root: Path | None = None,
                   known: dict[str, str] | None = None) -> list[dict]:
    """``[{"path", "sha256", "size"}]`` for every file under ``paths`` (paths relative to ``root``,
    default the working directory; :func:`write_record` passes the project root). ``known`` maps
    resolved paths (str) to a sha256 the caller already computed from the bytes it wrote or read
    (e.g. the MPI ranks of ``convert``, each for its own files); every other file is hashed here."""
    root = Path.cwd().resolve() if root is None else root
    known = known or {}
    return [{"path": record_path(f, root), "sha256": known.get(str(f.resolve())) or sha256_file(f),
             "size": f.stat().st_size} for f in iter_files(paths)]


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def library_versions() -> dict:
    """Versions of the libraries that shape the numbers. An imported module reports its own
    ``__version__``; one the stage never imported is read from its installed metadata (the same
    string), so a stage that does not need torch does not pay seconds to import it here."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for mod in ("numpy", "numba", "torch", "h5py", "scipy"):
        try:
            versions[mod] = sys.modules[mod].__version__ if mod in sys.modules else metadata.version(mod)
        except Exception:  # noqa: BLE001 - a missing optional library is recorded as None
            versions[mod] = None
    return versions


def cpu_description() -> dict:
    """The CPU a stage ran on and the math code paths torch was pinned to: bits computed by torch (or by
    numba code compiled for this host) can depend on both (docs/architecture.md, "Determinism")."""
    from .runtime import cpu_math_settings

    model = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"machine": platform.machine(), "model": model or platform.processor() or None,
            "math_paths": cpu_math_settings()}


def record_format(record: dict, path: str | os.PathLike) -> int:
    """The format version of the manifest record ``record`` read from ``path``: its ``format_version``,
    else its ``record_version`` (the name before version 3), else 0; a one-line error naming the file
    when it is newer than :data:`RECORD_VERSION`."""
    key = "format_version" if "format_version" in record or "record_version" not in record else "record_version"
    return format_version(record, RECORD_VERSION, path, "manifest record", key)


def migrate(record: dict, path: str | os.PathLike) -> dict:
    """The manifest record ``record`` read from ``path`` (any version up to :data:`RECORD_VERSION`) in
    the current version's shape, which is every older version's in all the keys a reader uses
    (stage, params, inputs, outputs, input_records): version 1 paths are relative to the working
    directory of the writer, which was the project root for every record written, and read as the
    later ones. The record is returned as stored, not a copy with its version key renamed: the
    ``input_records`` of later records cite it by :func:`record_digest` of its stored content."""
    record_format(record, path)
    return record


def load_records(profile_dir: Path) -> dict[str, dict]:
    """All records of one profile, keyed by stage name (:func:`migrate`); a corrupt record, or one of
    a newer version, is a one-line error."""
    records = {}
    for path in sorted(Path(profile_dir).glob("*.json")):
        try:
            rec = json.loads(path.read_text())
            if not isinstance(rec, dict) or not isinstance(rec.get("outputs"), list):
                raise ValueError("not a stage record (no outputs list)")
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            fail(f"{path}: unreadable manifest record ({exc})")
        records[path.stem] = migrate(rec, path)
    return records


DATA_STAGES = ("simulate", "convert", "decompose", "index")  # the stages whose outputs make up a dataset


def dataset_profile(mroot: str | os.PathLike, data_dir: str | os.PathLike, profile: str) -> str:
    """The profile under which the data stages of ``data_dir`` keep their records.

    ``profile`` when its own records name a data-stage output under ``data_dir``, or when no
    profile's do; else the one other profile whose data-stage records do (several: ``profile``).
    A profile that reads another profile's dataset (``config/study.yaml`` reads ``data/default``)
    then writes the records of a data stage it reruns beside the dataset's other records, not in a
    second copy under its own name, and two runs at once, one per profile, give their data stages
    the same profile (the workflow's data config, ``logs/data/<dataset>/config.yaml``, is shared).
    Only the first output of each record is looked at: a stage writes into one dataset."""
    mroot, target = Path(mroot), Path(data_dir).resolve()
    root = project_root(mroot)
    owners = set()
    for record in sorted(path for stage in DATA_STAGES for path in mroot.glob(f"*/{stage}.json")):
        try:
            outputs = json.loads(record.read_text()).get("outputs") or []
            first = resolve_record_path(outputs[0]["path"], root).resolve()
        except (OSError, ValueError, AttributeError, KeyError, IndexError, TypeError):
            continue  # unreadable records are reported by the stage that loads them (load_records)
        if first == target or target in first.parents:
            owners.add(record.parent.name)
    if profile in owners or len(owners) != 1:
        return profile
    return owners.pop()


def verify_inputs(cfg: dict, paths: Iterable[str | os.PathLike], hash_limit: int = HASH_LIMIT) -> int:
    """Check every file under ``paths`` that an upstream stage recorded as its output: same size,
    and the same sha256 when it is at most ``hash_limit`` bytes. Files no record lists are not
    checked (a user's own case, or a stage run without its upstream records). Returns the number
    of files checked; a mismatch is a one-line error naming the file and the record."""
    mroot = manifest_root(cfg)
    profile_dir = mroot / cfg["profile"]
    if not profile_dir.is_dir():
        return 0
    root = project_root(mroot)
    produced: dict[Path, tuple[str, dict]] = {}
    for stage, rec in load_records(profile_dir).items():  # version-1 records were written from the root too
        for entry in rec["outputs"]:  # recorded paths were resolved when written: normalising is enough
            produced[Path(os.path.normpath(resolve_record_path(entry["path"], root)))] = (stage, entry)
    checked = 0
    known: dict[Path, VerifiedFiles] = {}
    for f in iter_files(paths):
        hit = produced.get(f.resolve())
        if hit is not None:
            stage, entry = hit
            if f.parent not in known:
                known[f.parent] = VerifiedFiles(f.parent)
            known[f.parent].check(f, entry, f"the {stage} record {profile_dir / (stage + '.json')}", hash_limit, save=False)
            checked += 1
    for cache in known.values():
        cache.save()
    return checked


def remember_hashes(files: list[dict], root: Path) -> None:
    """Put the hashes a record just computed for ``files`` into the :class:`VerifiedFiles` caches."""
    known: dict[Path, VerifiedFiles] = {}
    for f in files:
        path = resolve_record_path(f["path"], root)
        if path.parent not in known:
            known[path.parent] = VerifiedFiles(path.parent)
        known[path.parent].remember(path, f["sha256"], save=False)
    for cache in known.values():
        cache.save()


def record_digest(record: dict) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()


def find_producers(records: dict[str, dict], input_files: list[dict]) -> list[dict]:
    """Records whose outputs include any of ``input_files`` (matched by sha256)."""
    wanted = {f["sha256"] for f in input_files}
    found = []
    for stage, rec in records.items():
        if wanted & {o["sha256"] for o in rec.get("outputs", [])}:
            found.append({"stage": stage, "record_sha256": record_digest(rec)})
    return found


def record_file(profile_dir: Path, stage: str, outputs: list, root: Path) -> Path:
    """Where the record of ``stage`` writing ``outputs`` goes: ``<stage>.json``, unless that file
    already records the same stage writing somewhere else (a hand-run ``--out`` beside the pipeline's
    run, say). The record then gets a name of its own, ``<stage>@<8 hex of the output paths>.json``,
    so that neither run overwrites the other's lineage; a rerun to the same place replaces its own."""
    canonical = profile_dir / f"{stage}.json"
    try:
        existing = json.loads(canonical.read_text())["outputs"]
    except (OSError, ValueError, KeyError, TypeError):  # absent or unreadable: the name is free to take
        return canonical
    targets = [Path(o).resolve() for o in outputs]
    for entry in existing:
        recorded = resolve_record_path(entry["path"], root).resolve()
        if any(recorded == t or t in recorded.parents for t in targets):
            return canonical
    if not existing:
        return canonical
    tag = hashlib.sha256("\n".join(sorted(map(str, targets))).encode()).hexdigest()[:8]
    return profile_dir / f"{stage}@{tag}.json"


def save_record(path: Path, record: dict) -> None:
    """Write ``record`` to the record file ``path`` atomically, as every record is stored (sorted keys)."""
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(record, indent=2, sort_keys=True, default=str) + "\n")


def write_record(cfg: dict, stage: str, params: dict, inputs: Iterable, outputs: Iterable,
                 known: dict[str, str] | None = None) -> Path:
    """Hash ``inputs``/``outputs`` (files or dirs) and write ``data_manifest/<profile>/<stage>.json``
    (or a name of its own when that one records another run's outputs: :func:`record_file`) and return
    its path; ``known``: sha256 already computed per resolved path (see :func:`describe_files`)."""
    profile = cfg["profile"]
    profile_dir = manifest_root(cfg) / profile
    profile_dir.mkdir(parents=True, exist_ok=True)
    root = project_root(manifest_root(cfg))
    outputs = list(outputs)
    path = record_file(profile_dir, stage, outputs, root)
    input_files = describe_files(inputs, root, known)
    record = {
        "format_version": RECORD_VERSION,
        "stage": stage,
        "profile": profile,
        "params": params,
        "package_version": __version__,
        "git_commit": git_commit(),
        "inputs": input_files,
        "outputs": (output_files := describe_files(outputs, root, known)),
        "input_records": find_producers({k: v for k, v in load_records(profile_dir).items() if k != path.stem},
                                        input_files),
        "versions": library_versions(),
        "cpu": cpu_description(),
    }
    save_record(path, record)
    remember_hashes(output_files, root)  # the next stage then only stats what it reads
    if path.stem != stage:
        console.print(f"manifest: {profile_dir / (stage + '.json')} records {stage} writing elsewhere; "
                      f"this run's record is {path}")
    return path
