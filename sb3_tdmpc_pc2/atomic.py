"""Atomic file writes: a reader, or a run resumed after a crash, finds the old file or the new one, never a part.

The file is written under a temporary name beside the target (same folder, so the same file system), then renamed
onto it with ``os.replace``, which is atomic on POSIX and Windows. It is created as a plain ``open()`` creates a file
(mode ``0o666`` less the umask, or the folder's default ACL), so others can read what SB3's own saves let them read.
"""

from __future__ import annotations

import io
import os
import secrets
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
    fd, tmp = _create_temporary(path)
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


#: The flags of a new binary file that must not exist yet (as ``tempfile.mkstemp``'s, without its mode 0600).
_CREATE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0)


def _create_temporary(path: Path) -> tuple[int, Path]:
    """A new file ``.NAME.RANDOM.tmp`` beside ``path``, open for writing: its descriptor and path.

    Created with mode ``0o666``, which the OS reduces by the umask as for ``open()`` (``tempfile.mkstemp``
    would make it 0600, readable by its owner only); ``O_EXCL`` makes the name ours alone.
    """
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, _CREATE_FLAGS, 0o666), tmp
        except FileExistsError:  # pragma: no cover  # another writer drew the same name: draw again
            continue
