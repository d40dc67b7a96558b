"""Format versions of the files urbannav writes and reads again (docs/architecture.md, "File formats").

Every artifact a later stage, a later release or another user reads carries a ``format_version``:
checkpoints (:data:`urbannav_cli.agents.checkpoint.FORMAT_VERSION`), block indices
(:data:`urbannav_cli.blocks.index.INDEX_VERSION`), Zermelo plans
(:data:`urbannav_cli.zermelo.plans.PLANS_VERSION`) and manifest records
(:data:`urbannav_cli.common.manifest.RECORD_VERSION`). A file written before its type had one is
version 0. Each type has one ``migrate()`` that takes its content as read, in any version up to the
current one, and returns it in the current version's shape, so readers use plain keys; a version
newer than the code is a one-line error (:func:`format_version`).
"""

from __future__ import annotations

import os

from .errors import fail


def format_version(content: dict, current: int, path: str | os.PathLike, what: str,
                   key: str = "format_version") -> int:
    """The format version ``content[key]`` of the ``what`` read from ``path`` (0 when absent); a
    one-line error naming the file and the version when it is not a non-negative int or is newer
    than ``current``, the newest this code reads."""
    version = content.get(key, 0)
    if not isinstance(version, int) or isinstance(version, bool) or version < 0:
        fail(f"{path}: not a readable {what} ({key} {version!r}, expected an integer up to {current})")
    if version > current:
        fail(f"{path}: {what} {key} {version} is newer than this urbannav reads ({current}); upgrade urbannav")
    return version
