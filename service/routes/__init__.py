"""One router per resource.

A module whose routes read frame parameters builds its router from the app's
:class:`~service.schemas.FrameSchemas` (``router(schemas)``); the others have a plain
``router``. :func:`routers` lists them all, in the order the docs show them.
"""

from __future__ import annotations

from fastapi import APIRouter

from ..schemas import FrameSchemas
from . import frames, health, meshes, stats, viewer, views


def routers(schemas: FrameSchemas) -> list[APIRouter]:
    return [health.router, meshes.router, frames.router(schemas), stats.router(schemas), views.router(),
            views.batch_router(schemas), viewer.router]
