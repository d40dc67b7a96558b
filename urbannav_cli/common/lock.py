"""One writer per output: an advisory lock file beside the output, safe against stale locks.

``output_lock(path)`` holds ``<parent>/.<name>.lock`` with ``fcntl.flock`` for the duration of a
write. The kernel drops a flock when its process dies (SIGKILL included), so a lock file left by a
killed writer never blocks the next run; the file is removed on release. The protocol (lock, then
check that the path still names the locked inode; unlink before unlocking) keeps two processes
from ever both holding a lock on the same path.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path
from typing import Iterator

from .errors import fail


def lock_path(path: str | os.PathLike) -> Path:
    """The lock file of output ``path``: ``<parent>/.<name>.lock``."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


@contextlib.contextmanager
def output_lock(path: str | os.PathLike, wait: bool = False) -> Iterator[Path]:
    """Hold the write lock of output ``path`` (a file or directory); a second writer gets a one-line
    error, or with ``wait`` waits until the first has released it (a shared cache that one process
    fills for all)."""
    lock = lock_path(path)
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
                fail(f"{Path(path)}: another process (pid {holder}) is writing this output "
                     f"(lock {lock}); wait for it to finish")
            raise
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the previous holder removed the file between our open and flock: retry
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield lock
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock)
        os.close(fd)
