from fastapi import APIRouter, Request

from .. import __version__
from ..responses import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, summary="Liveness check (never needs a token)")
def health(request: Request) -> Health:
    return Health(version=__version__, engine=request.app.state.engine)
