"""The viewer: ``/`` is a page that drives this API from the browser; its files are under ``/static/``.

The page needs no token to load (it holds no data): it asks the user for one when the API
answers 401, and sends it with every call. Not part of the API, so not in the OpenAPI schema.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

STATIC = Path(__file__).resolve().parent.parent / "static"
#: Only the files shipped in the folder, so no path can reach outside it.
FILES = {p.name: p for p in STATIC.iterdir() if p.is_file()}
#: Revalidate every time (ETag answers 304): a new version shows on the next reload.
NO_STALE = {"Cache-Control": "no-cache"}

router = APIRouter(include_in_schema=False)


@router.get("/")
def viewer() -> FileResponse:
    return FileResponse(FILES["index.html"], headers=NO_STALE)


@router.get("/static/{name}")
def static_file(name: str) -> FileResponse:
    path = FILES.get(name)
    if path is None:
        raise HTTPException(404, f"static: no file {name!r}")
    return FileResponse(path, headers=NO_STALE)
