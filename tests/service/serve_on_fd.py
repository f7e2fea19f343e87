"""Serve ``service.app:app`` with uvicorn on a listening socket inherited from the tests:
``python tests/service/serve_on_fd.py FD LOG_LEVEL`` (how ``service_support.Server`` starts it).

The tests bind the socket themselves (``service_support.HeldPort``), so a server restarted on
its port never races another process for it. Not ``uvicorn --fd``: that wraps the descriptor
as a Unix socket, and asyncio then leaves Nagle's algorithm on for every TCP connection.

Fault injection, for the kill tests only: with ``VOXCAST_TEST_STOP_MID_SAVE=<marker path>`` in
the environment, every voxel grid save writes the first half of its bytes to the file it was
given, flushes them, writes that file's path and that count into the marker, and waits
forever: the test then knows a save is under way, and what its file holds, when it kills the
process. (Not SIGSTOP: a stopped process can be continued by a SIGCONT it does not control,
and a save held so went on to the end once in three runs here.)
"""

from __future__ import annotations

import os
import socket
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[0] = str(ROOT)  # as `python -m uvicorn` run from the repository root


def _stop_mid_save(marker: Path) -> None:
    import io

    import engine

    save = engine.VoxelGrid.save

    def half_then_stop(self, file) -> None:
        buf = io.BytesIO()
        save(self, buf)
        data = buf.getvalue()
        file.write(data[: len(data) // 2])
        file.flush()
        tmp = marker.with_name(marker.name + ".tmp")
        tmp.write_text(f"{getattr(file, 'name', '')}\n{len(data) // 2}")
        os.replace(tmp, marker)  # whole when it appears
        threading.Event().wait()  # never set: this save goes no further until the process is killed
        file.write(data[len(data) // 2:])

    engine.VoxelGrid.save = half_then_stop


def main() -> None:
    sock = socket.socket(fileno=int(sys.argv[1]))  # family and type read from the descriptor
    if os.environ.get("VOXCAST_TEST_STOP_MID_SAVE"):
        _stop_mid_save(Path(os.environ["VOXCAST_TEST_STOP_MID_SAVE"]))
    import uvicorn

    uvicorn.Server(uvicorn.Config("service.app:app", log_level=sys.argv[2])).run(sockets=[sock])


if __name__ == "__main__":
    main()
