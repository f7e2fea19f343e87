"""The tail every route that renders shares (frames, thumbnails, turntables, batches).

An answer is a pure function of the mesh's bytes and the request (``service.caching``), so a
request whose ``If-None-Match`` holds its ETag is answered before anything renders; any other
renders on the render gate's threads (a bounded number, a bounded queue), never on the event
loop. One function, so that no route can render first and compare tags after.
"""

from __future__ import annotations

from typing import Callable

from fastapi import Request, Response

from ..admission import RenderGate
from ..caching import Counter, not_modified
from ..settings import Settings


async def render_unless_matched(request: Request, gate: RenderGate, settings: Settings, etag: str,
                                if_none_match: str | None, method: str,
                                work: Callable[[dict[str, str], Counter], Response],
                                what: str = "frame") -> Response:
    """The 304 (a GET) or 412 (a POST) of :func:`service.caching.not_modified` when
    ``if_none_match`` matches ``etag``, unrendered; else ``work(cached, counter)`` on ``gate``'s
    threads: ``cached`` the caching headers of the full answer, ``counter`` the app's count of
    frames rendered (``/health``). ``what`` names the answer in a 412's detail. Cost: one parse
    of the header before anything is rendered."""
    done, cached = not_modified(etag, bool(settings.token), if_none_match, method, what=what)
    if done is not None:
        return done
    counter = request.app.state.frames_rendered
    return await gate.run(request, lambda: work(cached, counter))
