"""Temp files owned through a lock, so that a cleanup never removes another process's live file.

A temp file's writer holds an exclusive ``fcntl.flock`` on it from the moment it creates it
until it has moved it into place or removed it; the kernel drops the lock when the process
dies, however it dies. A cleanup takes the lock without waiting: if it gets it, nobody owns
the file and it goes; if not, its owner is alive. Unlike a pid in the name this holds across
restarts (a new process may reuse a dead one's pid) and across containers sharing a volume
(whose pids are not each other's).

Creating and locking are two system calls: a cleanup that comes between them may remove the
new file. The writer notices (once locked, the path is no longer its file) and creates it again.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
from pathlib import Path
from typing import IO

log = logging.getLogger("voxcast.tmpfiles")

#: Tries at creating a file that cleanups keep removing before it is locked: one is the rule.
_TRIES = 5


def _is_file_of(path: Path, fd: int) -> bool:
    try:
        return os.stat(path).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False


def create_owned(path: Path, mode: str = "xb") -> IO:
    """A new file at ``path`` (it must not exist), open and locked by this process."""
    for _ in range(_TRIES):
        f = open(path, mode)
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)  # waits only while a cleanup holds it, an instant
            if _is_file_of(path, f.fileno()):
                return f
        except BaseException:
            f.close()
            raise
        f.close()  # a cleanup removed it between its creation and the lock: create it again
    raise OSError(f"could not create {path}: removed by cleanups {_TRIES} times before it was locked")


def remove_if_abandoned(path: Path) -> bool:
    """Remove ``path`` if no live process holds its lock."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False  # its owner is alive
        with contextlib.suppress(OSError):
            if _is_file_of(path, fd):  # still the file we locked, not one moved there since
                os.unlink(path)
                log.info("removed abandoned temp file %s", path)
                return True
        return False
    finally:
        os.close(fd)
