from fastapi import APIRouter

from .. import __version__
from ..responses import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, summary="Liveness check (never needs a token)")
async def health() -> Health:  # on the event loop: never queued behind renders
    return Health(version=__version__)
