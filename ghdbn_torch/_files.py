"""Atomic file output, written once for every file the package writes.

:func:`atomic_write` has a callback write the whole file to a temporary file beside the target
(``<target name>.<random>.tmp``), flushes it to disk (``os.fsync``), gives it the user's umask
permissions (``0o666 & ~umask``; ``mkstemp`` makes it ``0o600``), renames it over the target
(``os.replace``) and syncs the folder. A crash or interrupt never leaves half a file: the old file stays
as it was, and the temporary file is removed on any exception, ``KeyboardInterrupt`` included. Only a
process killed outright can leave a ``*.tmp`` behind; it is safe to delete.
"""
from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write"]


def umask() -> int:
    """The process's umask (read by setting it and putting it back at once)."""
    old = os.umask(0o022)
    os.umask(old)
    return old


def atomic_write(path, write: Callable[[str], None]) -> None:
    """Write ``path`` atomically: ``write(tmp)`` writes the whole file to the temporary path ``tmp``."""
    path = Path(path)
    folder = path.parent
    folder.mkdir(parents=True, exist_ok=True)
    mode = 0o666 & ~umask()
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=folder)
    try:
        os.close(fd)
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # after writing: a umask such as 0o222 leaves no write permission
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_folder(folder)


def _fsync_folder(folder: Path) -> None:
    """Make the rename durable: fsync the folder, where the OS lets a folder be opened (not on Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on a folder
        pass
    finally:
        os.close(fd)
