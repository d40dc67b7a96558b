"""urbannav: UAV navigation in a time-resolved 3D turbulent urban flow (Tonti & Vinuesa 2025).

Subpackages, in the order data flows (a module imports only from those to its left):
``common`` → ``nek`` → ``simulate`` → ``grid`` → ``blocks`` → ``flow`` → ``env`` → ``agents``
→ ``zermelo`` → ``evaluate`` → ``report``; ``data`` reads the manifest records.
"""

__version__ = "0.1.0"

# Before any kernel module: numba's cache locator, keyed by each kernel file's import closure.
from .common import numba_cache as _numba_cache  # noqa: E402, F401
