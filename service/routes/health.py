from fastapi import APIRouter, Request

from .. import __version__
from ..responses import Health
from .errors import errors

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, summary="Liveness check (never needs a token)",
            responses=errors(413))
async def health(request: Request) -> Health:  # on the event loop: never queued behind renders
    return Health(version=__version__, engine=request.app.state.engine,
                  frames_rendered=request.app.state.frames_rendered.value)
