"""Where numba's on-disk cache lives, keyed so that it cannot go stale and so that an edit recompiles
only the kernels that depend on it (docs/architecture.md, "numba cache").

numba's ``cache=True`` keys a cached kernel on the source file of the *decorated* function only
(its path, size and mtime). A kernel that inlines a jitted function from another file, e.g.
``env/kernels.py`` calling ``flow/kernels.velocity_at``, keeps the old machine code after that
other file changes (numba issue #1833); a global constant imported from another module is frozen
into the machine code the same way.

This module, imported by ``urbannav_cli/__init__.py`` before any kernel module, therefore puts a
locator of its own (:class:`urbannav_cli.common.numba_locator.PackageCacheLocator`) first in numba's
list (``NUMBA_CACHE_LOCATOR_CLASSES``). For a function defined in a file of this package, the locator
caches it in a folder named by that file and by :func:`file_digest`: a sha256 over the numba version
and the bytes of the file and of every package module it imports, directly or through others
(:func:`import_closure`). Editing ``flow/kernels.py`` therefore selects fresh folders for
``flow/kernels.py``, ``flow/block_kernels.py``, ``env/kernels.py`` and ``zermelo/rollout.py``, which
inline it, and leaves the simulator's and the grid's kernels cached. The digest also serves as the
cache's source stamp, so a fresh clone or a ``touch`` of the same bytes reuses the cache (numba's own
stamp is the file's mtime).

The folders live in ``$URBANNAV_NUMBA_CACHE`` when that variable is set, else in
``$XDG_CACHE_HOME/urbannav/numba`` (``~/.cache/urbannav/numba``), as ``<module>-<digest>``, e.g.
``env.kernels-3f0c…``. Folders of older digests are never read again and may be deleted at any time.
Functions of other packages keep numba's own locators (a ``NUMBA_CACHE_DIR`` you set applies to
them). Child processes (MPI ranks, Snakemake jobs) inherit the settings through the environment.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import os
import sys
from importlib.metadata import version
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
"""The ``urbannav_cli`` folder whose files the locator keys."""

LOCATOR = "urbannav_cli.common.numba_locator.PackageCacheLocator"
"""The locator class numba tries first (``NUMBA_CACHE_LOCATOR_CLASSES``)."""

NUMBA_LOCATORS = "UserProvidedCacheLocator,InTreeCacheLocator,UserWideCacheLocator,IPythonCacheLocator,ZipCacheLocator"
"""numba's own locator chain (``numba.core.caching._CacheImpl._locator_classes``), tried after ours."""


def _module_file(parts: tuple[str, ...], root: Path) -> Path | None:
    """The file of module ``parts`` (``("urbannav_cli", "flow", "kernels")``) under ``root``'s parent."""
    base = root.parent.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def direct_imports(path: Path, root: Path = PACKAGE_ROOT) -> set[Path]:
    """The package files that ``path`` imports (anywhere in it, function bodies included): each
    ``from .x import y`` gives the file of ``x`` and, where ``y`` is a submodule, the file of ``y``."""
    parts = path.resolve().relative_to(root.parent.resolve()).with_suffix("").parts
    package = parts[:-1]  # the package a relative import starts from (an __init__'s too)
    found: set[Path] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            module = tuple(node.module.split(".")) if node.module else ()
            full = package[:len(package) - node.level + 1] + module if node.level else module
            candidates = [full] + [full + (alias.name,) for alias in node.names]
        elif isinstance(node, ast.Import):
            candidates = [tuple(alias.name.split(".")) for alias in node.names]
        else:
            continue
        for module_parts in candidates:
            if module_parts and module_parts[0] == root.name:
                file = _module_file(module_parts, root)
                if file is not None:
                    found.add(file.resolve())
    return found


def import_closure(path: Path, root: Path = PACKAGE_ROOT) -> list[Path]:
    """``path`` and every package file it imports, directly or through other package files, sorted."""
    seen = {Path(path).resolve()}
    todo = list(seen)
    while todo:
        for dep in direct_imports(todo.pop(), root):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return sorted(seen, key=lambda p: p.relative_to(root.resolve()).as_posix())


@functools.lru_cache(maxsize=None)
def _digest(path: Path, root: Path) -> str:
    h = hashlib.sha256(f"numba {version('numba')}\n".encode())
    for dep in import_closure(path, root):
        h.update(dep.relative_to(root).as_posix().encode() + b"\0")
        h.update(dep.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def file_digest(path: str | Path, root: Path = PACKAGE_ROOT) -> str:
    """16 hex digits of sha256 over the numba version and the relative path and bytes of each file of
    :func:`import_closure`; computed once per process and file (a kernel is compiled from the source
    the process imported)."""
    return _digest(Path(path).resolve(), Path(root).resolve())


def cache_folder(path: str | Path, root: Path = PACKAGE_ROOT) -> Path:
    """The folder the kernels defined in ``path`` (a file under ``root``) are cached in."""
    path, root = Path(path).resolve(), Path(root).resolve()
    module = ".".join(path.relative_to(root).with_suffix("").parts)
    return cache_root() / f"{module}-{file_digest(path, root)}"


def cache_root() -> Path:
    """The folder holding one cache folder per (kernel file, digest) (see the module docstring)."""
    explicit = os.environ.get("URBANNAV_NUMBA_CACHE")
    if explicit:
        return Path(explicit).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "urbannav" / "numba"


def configure() -> str:
    """Put :data:`LOCATOR` first in numba's locator list; returns the list.

    Must run before the first ``@njit(cache=True)`` decorator of the package executes: numba picks a
    function's locator when it decorates it. numba is not imported here: it reads
    ``NUMBA_CACHE_LOCATOR_CLASSES`` when it is first imported (and on every config reload); if it is
    already imported, its config is updated as well. A list the user set is kept after ours.
    """
    chosen = os.environ.get("NUMBA_CACHE_LOCATOR_CLASSES", "").strip()
    if LOCATOR not in chosen.split(","):
        chosen = ",".join(filter(None, (LOCATOR, chosen or NUMBA_LOCATORS)))
    os.environ["NUMBA_CACHE_LOCATOR_CLASSES"] = chosen  # numba's import and config reloads, child processes
    if "numba" in sys.modules:
        sys.modules["numba"].config.CACHE_LOCATOR_CLASSES = chosen
    return chosen


configure()
