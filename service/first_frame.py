"""A fresh upload's first frame, built before anyone asks for it.

The viewer shows an upload at a coarse resolution first (64^3), then at the resolution chosen.
Left to the frame request, that coarse build starts only after the upload's answer has reached
the page and the page has sent the frame. The voxelization is most of the first frame's time,
and for a large mesh mostly a cost per triangle (a 270,000-triangle scan, 2 cores at load 8:
0.9 s at 16^3, 1.2-1.4 s at 64^3, 1.7 s at 128^3; the structure's build 0.03 s, the frame's
render 0.05-0.2 s: bench/first_frame.py). So the upload starts it as it answers, on one
background thread, and the frame request that arrives while it runs joins it through the cache's
single flight (``LRUCache.get_or_build``: one build per key, the others wait for it): no work
twice, and the frame answers ``X-Cache: hit``. It is asked for (``POST /meshes?prepare=64&
prepare_structure=k3tree``, as the viewer does), never implied: a client that uploads and then asks
for other frames gets the grids it asks for, and the service its usual behaviour.

Cost: bounded like any build (the pipeline's own checks: the upload's triangle limit, the
voxelization's pairs, the build memory and ``VOXCAST_MAX_BUILDS``); at most one such build runs
and one more waits: an upload beyond that starts none (its first frame builds when asked), so a
burst of uploads queues no work nobody asked for. A build that fails is dropped here: the frame
request meets the same refusal and answers it (a 422, a 503). The grid's save to the store runs
after the structure is cached (``Pipeline.structure(saves=...)``): at 64^3 the 270,000-triangle
scan's grid with its triangle pairs is 7.8 MB and took about as long to write as to voxelize
(0.95 s against 1.8 s, 2 cores at load 15); a disk that is full then fails nobody's request (the
grid is served from memory, unsaved, as on a read-only disk), and a mesh deleted before the save
leaves no file (``Pipeline._save`` checks its generation, as every save does).
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor

from .pipeline import Pipeline
from .store import MeshRecord

log = logging.getLogger("voxcast")


class FirstFrames:
    """Builds an upload's first structure ahead of its frame (see the module docstring)."""

    def __init__(self, pipeline: Pipeline, waiting: int = 1):
        self.pipeline = pipeline
        self._room = threading.BoundedSemaphore(1 + waiting)
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="voxcast-first-frame")

    def start(self, record: MeshRecord, resolution: int, kind: str) -> str:
        """Queue the build of ``record``'s ``kind`` structure at ``resolution`` and return at once:
        ``started``, else ``cached`` (built already) or ``busy`` (no room left: the first frame
        then builds it itself)."""
        if self.pipeline.cache.peek(("structure", record.content_key, resolution, kind)):
            return "cached"
        if not self._room.acquire(blocking=False):
            return "busy"
        try:
            self._executor.submit(self._build, record, resolution, kind)
        except RuntimeError:  # shut down
            self._room.release()
            return "busy"
        return "started"

    def _build(self, record: MeshRecord, resolution: int, kind: str) -> None:
        saves: list = []
        try:
            # contours=True: the service voxelizes with them anyway, and the viewer's first frames
            # are contour frames (a level of a finer stored grid has none: voxelized here instead).
            # The grid's save after the structure is cached: the first frame waits for neither.
            self.pipeline.structure(record, resolution, kind, contours=True, saves=saves)
            for save in saves:
                save()
        except Exception as e:  # noqa: BLE001 - the frame request meets it again and answers it
            log.info("the structure of %s asked with the upload was not built ahead: %s", record.id, e)
        finally:
            self._room.release()

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
