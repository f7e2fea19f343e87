"""HTTP caching of frames: a strong ETag, Cache-Control for a CDN, If-None-Match (RFC 9110).

A frame is a pure function of the mesh's bytes (its SHA-256), the engine and encoder that
made it and the request, so its ETag is a hash of exactly those: the request normalised
(every default filled in, as the POST body's model holds it, keys sorted, ``quality``
dropped where the format ignores it), so that a GET and a POST of the same scene share
it. Such an answer never goes stale: ``Cache-Control: public, max-age=<1 year>,
immutable``, ``private`` instead when the server needs a token (a shared cache must not
hand a protected frame to anyone who asks). Error answers are never stored
(:class:`NoStoreErrors`). Cost: one SHA-256 of a few hundred bytes a request.

Thumbnails, turntables and batches (``service.routes.views``) are tagged the same way, each
with its own ``kind`` (a thumbnail and a frame of the same pixels are different answers).
"""

from __future__ import annotations

import hashlib
import json
import re
import threading
from typing import Any, Awaitable, Callable

from fastapi import Response
from fastapi.responses import JSONResponse

import engine
from engine.png import pillow_version, png_encoder

from . import __version__

#: a year: "immutable" answers need no revalidation, and a year is what caches honour
MAX_AGE = 365 * 24 * 3600
#: RFC 9110 entity-tag: [W/] DQUOTE *etagc DQUOTE, etagc = %x21 / %x23-7E / obs-text (a comma may be inside)
_ENTITY_TAG = re.compile(r'\s*(W/)?"([\x21\x23-\x7e\x80-\xff]*)"\s*(?:,|$)')


#: a frame request's fields that tag its answer only when set (a request without them has the
#: tag it had before they existed): the deadline's, which pick the frame rather than make it
#: ``surface`` at "voxel" too: a voxel frame is the bytes it was before contours existed (the
#: surface is tagged whatever the default is: only "voxel" is left out)
_UNSET_UNTAGGED = {"deadline_ms": None, "deadline_effects": False, "surface": "voxel"}


def _normalised(fields: dict) -> dict:
    """A frame request's fields with ``quality`` dropped where its format ignores it, and the
    deadline's dropped where unset."""
    if fields.get("format") not in engine.LOSSY_FORMATS:
        fields.pop("quality", None)
    if fields.get("deadline_ms") is None:  # deadline_effects is ignored without one
        fields.pop("deadline_effects", None)
    for name, unset in _UNSET_UNTAGGED.items():
        if name in fields and fields[name] == unset:
            del fields[name]
    return fields


def frame_etag(sha256: str, request: Any, kind: str = "frame", extra: dict | None = None,
               pillow: bool = False) -> str:
    """The strong ETag (quoted) of the ``kind`` answer of a request model for the mesh of this hash.

    ``extra``: what else decides the answer's bytes that the model does not hold (a thumbnail's
    resolution, chosen from its size and the server's cap). ``pillow``: Pillow encodes the answer
    whatever its ``format`` says (an animation, a contact sheet), so its version is part of the tag;
    a batch's ``frames`` are normalised one by one, and Pillow's version counts when one is lossy.
    The engine's PNG deflater (``engine.png.png_encoder``: ISA-L or zlib, its version, the CPU's
    architecture) is part of every tag: the same pixels written by another one are other bytes."""
    fields = _normalised(request.model_dump(mode="json"))
    frames = fields.get("frames")
    if isinstance(frames, list):
        fields["frames"] = [_normalised(f) for f in frames]
        pillow = pillow or any(f.get("format") in engine.LOSSY_FORMATS for f in frames)
    pillow = pillow or fields.get("format") in engine.LOSSY_FORMATS
    key = {"kind": kind, "mesh": sha256, "engine": engine.__version__, "service": __version__,
           "pillow": pillow_version() if pillow else "", "png": png_encoder(), "request": fields,
           **({"extra": extra} if extra else {})}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return f'"{digest[:32]}"'


def cache_control(token: bool) -> str:
    return f"{'private' if token else 'public'}, max-age={MAX_AGE}, immutable"


def deadline_cache_control(token: bool) -> str:
    """A frame answered under a deadline: stored, but revalidated (``no-cache``) each time, since
    the same request may get a finer frame once the server has built or measured more; its
    ETag is the frame's, so an unchanged choice revalidates as 304."""
    return f"{'private' if token else 'public'}, no-cache"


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


def not_modified(etag: str, token: bool, if_none_match: str | None, method: str,
                 what: str = "frame") -> tuple[Response | None, dict[str, str]]:
    """(the answer to a request whose If-None-Match matched ``etag``, else None; the caching
    headers of its full answer).

    The caller checks it after the mesh was found (a deleted mesh is a 404, never a stale 304)
    and the request validated, before anything is rendered. A GET gets 304; any other method
    412 (RFC 9110, 13.1.2), a JSON ``detail`` naming ``what`` was not rendered."""
    cached = {"ETag": etag, "Cache-Control": cache_control(token)}
    if not none_match(if_none_match, etag):
        return None, cached
    if method == "GET":
        return Response(status_code=304, headers=cached), cached
    return JSONResponse(status_code=412, headers={"ETag": etag},
                        content={"detail": f"If-None-Match: the {what}'s ETag matched (a POST answers 412, "
                                           f"not 304); the {what} was not rendered"}), cached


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
