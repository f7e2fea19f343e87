"""HTTP caching of frames: a strong ETag, Cache-Control for a CDN, If-None-Match (RFC 9110).

A frame is a pure function of the mesh's bytes (its SHA-256), the engine and encoder that
made it and the request, so its ETag is a hash of exactly those: the request normalised
(every default filled in, as the POST body's model holds it, keys sorted, ``quality``
dropped where the format ignores it), so that a GET and a POST of the same scene share
it. Such an answer never goes stale: ``Cache-Control: public, max-age=<1 year>,
immutable``, ``private`` instead when the server needs a token (a shared cache must not
hand a protected frame to anyone who asks). Error answers are never stored
(:class:`NoStoreErrors`). Cost: one SHA-256 of a few hundred bytes a request.
"""

from __future__ import annotations

import hashlib
import json
import re
import threading
from typing import Any, Awaitable, Callable

import engine
from engine.png import pillow_version

from . import __version__

#: a year: "immutable" answers need no revalidation, and a year is what caches honour
MAX_AGE = 365 * 24 * 3600
#: RFC 9110 entity-tag: [W/] DQUOTE *etagc DQUOTE, etagc = %x21 / %x23-7E / obs-text (a comma may be inside)
_ENTITY_TAG = re.compile(r'\s*(W/)?"([\x21\x23-\x7e\x80-\xff]*)"\s*(?:,|$)')


def frame_etag(sha256: str, request: Any, kind: str = "frame") -> str:
    """The strong ETag (quoted) of the ``kind`` answer of a request model for the mesh of this hash."""
    fields = request.model_dump(mode="json")
    if fields.get("format") not in engine.LOSSY_FORMATS:
        fields.pop("quality", None)
    key = {"kind": kind, "mesh": sha256, "engine": engine.__version__, "service": __version__,
           "pillow": pillow_version() if fields.get("format") in engine.LOSSY_FORMATS else "",
           "request": fields}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return f'"{digest[:32]}"'


def cache_control(token: bool) -> str:
    return f"{'private' if token else 'public'}, max-age={MAX_AGE}, immutable"


def none_match(header: str | None, etag: str) -> bool:
    """Whether If-None-Match ``header`` matches ``etag`` (so the condition is false and the answer
    is 304): ``*`` matches any current representation, a list matches when one of its tags
    equals ``etag`` by the weak comparison (``W/"x"`` matches ``"x"``). A malformed header
    matches nothing (the full answer is sent)."""
    if header is None:
        return False
    text = header.strip()
    if text == "*":
        return True
    opaque = etag[1:-1]
    pos, found = 0, False
    while pos < len(text):
        m = _ENTITY_TAG.match(text, pos)
        if m is None or m.end() == pos:
            return False
        found = found or m.group(2) == opaque
        pos = m.end()
    return found


class Counter:
    """A thread-safe count (the frames this process rendered: /health shows it)."""

    def __init__(self) -> None:
        self.value = 0
        self._lock = threading.Lock()

    def add(self, n: int = 1) -> None:
        with self._lock:
            self.value += n


class NoStoreErrors:
    """ASGI middleware: an answer of status >= 400 without its own Cache-Control gets
    ``Cache-Control: no-store``, so that no cache keeps an error in place of a frame."""

    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope: dict, receive: Callable[[], Awaitable[dict]],
                       send: Callable[[dict], Awaitable[None]]) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_no_store(message: dict) -> None:
            if message["type"] == "http.response.start" and message["status"] >= 400:
                headers = list(message.get("headers", []))
                if not any(k.lower() == b"cache-control" for k, _ in headers):
                    message = {**message, "headers": headers + [(b"cache-control", b"no-store")]}
            await send(message)

        await self.app(scope, receive, send_no_store)
