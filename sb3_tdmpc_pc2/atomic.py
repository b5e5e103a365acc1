"""Atomic file writes: a reader, or a run resumed after a crash, finds the old file or the new one, never a part.

The file is written under a temporary name beside the target (same folder, so the same file system), then renamed
onto it with ``os.replace``, which is atomic on POSIX and Windows.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def write_atomically(path: Path, write: Callable[[io.BufferedWriter], object]) -> None:
    """Call ``write(file)`` on a binary temporary file beside ``path``, then rename it onto ``path``.

    The folder of ``path`` is created when missing. When ``write`` raises (or the process is interrupted), the
    temporary file is removed and ``path`` keeps its former content; only a killed process leaves a
    ``.NAME.*.tmp`` file behind.

    :param write: called once with the open binary file (an ``io.BufferedWriter``: both a ``BinaryIO`` and an
        ``io.BufferedIOBase``, so SB3's ``save(path_or_file)`` and ``pickle.dump`` take it); its return value is
        ignored
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
