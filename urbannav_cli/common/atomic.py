"""Write-then-rename outputs, so a failed stage leaves no partial file or directory.

Temporary siblings are named ``.<name>.tmp-<pid>@<host>-<random>``. A stage killed outright (SIGKILL,
or SIGTERM, which skips ``finally``) cannot remove its own; the next write of the same output
removes every such sibling whose process is gone (:func:`clean_stale`), so nothing accumulates.
Directory outputs also hold the output's write lock (:mod:`.lock`) while they are written: a
second concurrent writer is refused instead of racing the first.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import uuid
from pathlib import Path
from typing import Iterator

from .lock import output_lock

_TMP = re.compile(r"\.tmp-(?:(?P<pid>\d+)@(?P<host>[A-Za-z0-9]*)-)?[0-9a-f]{8}$")
_HOST = re.sub(r"[^A-Za-z0-9]", "", socket.gethostname())[:32]  # a pid is only judged on its own host


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def tmp_sibling(path: str | os.PathLike) -> Path:
    """A fresh temporary sibling name of ``path`` that :func:`clean_stale` can attribute to this process."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}@{_HOST}-{uuid.uuid4().hex[:8]}")


def clean_stale(path: str | os.PathLike) -> list[Path]:
    """Remove the temporaries in ``path``'s folder left by processes of this host that no longer
    run (any output's: a killed run may have been writing another file of the folder), and
    unattributed temporaries of ``path`` itself from older versions; returns what was removed."""
    path = Path(path)
    removed: list[Path] = []
    prefix = f".{path.name}.tmp-"
    if not path.parent.is_dir():
        return removed
    for p in path.parent.iterdir():
        if not p.name.startswith(".") or ".tmp-" not in p.name:
            continue
        m = _TMP.search(p.name)
        if m is None or (m["pid"] is None and not p.name.startswith(prefix)):
            continue
        if m["pid"] is not None and (m["host"] != _HOST or int(m["pid"]) == os.getpid() or _alive(int(m["pid"]))):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
        removed.append(p)
    return removed


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary sibling path; on success rename it onto ``path``, on error delete it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path)
    tmp = tmp_sibling(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def replace_dir(tmp: Path, path: Path) -> None:
    """Move directory ``tmp`` onto ``path``; an existing ``path`` is renamed aside first and removed
    after, so ``path`` is never missing while a complete old or new version exists."""
    old = None
    if path.exists():
        old = tmp_sibling(path)
        os.replace(path, old)
    os.replace(tmp, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary sibling directory; on success it replaces ``path`` (old content removed).

    Holds the write lock of ``path`` throughout: a concurrent second writer gets a one-line error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with output_lock(path):
        clean_stale(path)
        tmp = tmp_sibling(path)
        tmp.mkdir()
        try:
            yield tmp
            replace_dir(tmp, path)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
