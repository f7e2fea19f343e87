"""Temp files owned through a lock, so that a cleanup never removes another process's live file.

A temp file's writer holds an exclusive ``fcntl.flock`` on it from the moment it creates it
until it has moved it into place or removed it; the kernel drops the lock when the process
dies, however it dies. A cleanup takes the lock without waiting: if it gets it, nobody owns
the file and it goes; if not, its owner is alive. Unlike a pid in the name this holds across
restarts (a new process may reuse a dead one's pid) and across containers sharing a volume
(whose pids are not each other's).
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import time
from pathlib import Path
from typing import IO

log = logging.getLogger("voxcast.tmpfiles")

#: A file this young is left alone even when unlocked: its writer may be between creating it
#: and locking it (two system calls apart).
GRACE_S = 2.0


def create_owned(path: Path, mode: str = "xb") -> IO:
    """A new file at ``path`` (it must not exist), open and locked by this process."""
    f = open(path, mode)
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise
    return f


def remove_if_abandoned(path: Path) -> bool:
    """Remove ``path`` if no live process holds its lock (and it is older than GRACE_S)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        st = os.fstat(fd)
        if time.time() - st.st_mtime < GRACE_S:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False  # its owner is alive
        with contextlib.suppress(OSError):
            if os.stat(path).st_ino == st.st_ino:  # still the file we locked, not one moved there since
                os.unlink(path)
                log.info("removed abandoned temp file %s", path)
                return True
        return False
    finally:
        os.close(fd)
