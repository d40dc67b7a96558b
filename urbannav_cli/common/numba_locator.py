"""numba cache locator for this package's kernels (see :mod:`urbannav_cli.common.numba_cache`).

Imported by numba itself, through ``NUMBA_CACHE_LOCATOR_CLASSES``, when it decorates the first
``cache=True`` function; it imports numba's caching module, so it is kept apart from
``numba_cache``, which runs before numba is imported.
"""

from __future__ import annotations

from pathlib import Path

from numba.core.caching import _CacheLocator

from .numba_cache import PACKAGE_ROOT, cache_folder, file_digest


class PackageCacheLocator(_CacheLocator):
    """Caches a function defined in a file of ``urbannav_cli`` in
    :func:`~urbannav_cli.common.numba_cache.cache_folder` of that file; declines (returns None from
    :meth:`from_function`) every other function, which then goes to numba's own locators.

    The source stamp is the file's import-closure digest, not its mtime: the same bytes reuse the
    cache in any checkout, and a changed dependency can never be read with a stale stamp.
    """

    def __init__(self, py_func, py_file: str):
        self._py_file = Path(py_file).resolve()
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(cache_folder(self._py_file))

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> str:
        return file_digest(self._py_file)

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file: str):
        path = Path(py_file).resolve()
        if not path.is_file() or not path.is_relative_to(PACKAGE_ROOT.resolve()):
            return None
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:  # an unwritable cache folder: numba's next locator
            return None
        return self
