"""The error answers a route can give, and the headers of its answers, as its OpenAPI ``responses``
document them."""

from __future__ import annotations

from typing import Any

from ..responses import ErrorResponse

_DESCRIPTIONS = {
    400: "malformed request (e.g. a multipart body without a boundary, an empty name, a body that cannot be read)",
    401: "VOXCAST_TOKEN is set and the bearer token is missing or wrong",
    403: "built-in samples cannot be deleted",
    404: "no mesh with this id",
    412: "If-None-Match matched the frame's ETag (a POST; a GET answers 304): nothing was rendered",
    413: "the body is over its limit (VOXCAST_MAX_UPLOAD_BYTES for an upload, VOXCAST_MAX_BODY_BYTES for "
         "any other), or the mesh has more triangles than VOXCAST_MAX_TRIANGLES",
    415: "unsupported Content-Type (an upload that is not a mesh type; a frame body that is not JSON)",
    422: "a parameter is invalid (the detail names it: a query parameter, or a body field such as "
         "`lights.0.direction`), the file is not a usable mesh, the camera is degenerate, the structure "
         "would exceed VOXCAST_MAX_STRUCTURE_BYTES, the voxelization VOXCAST_MAX_VOXELIZE_PAIRS, a build "
         "VOXCAST_BUILD_MEMORY_BYTES, or the frame's rays (primary, shadow and AO) VOXCAST_MAX_RAYS",
    503: "busy: the renders' or builds' slots and queue are full (VOXCAST_RENDER_QUEUE, VOXCAST_BUILD_QUEUE); "
         "retry after the Retry-After header's seconds",
    507: "the data volume is full (or read-only): the upload, or the voxel grid a frame needed, was not "
         "stored, and nothing of it was kept",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {c: {"model": ErrorResponse, "description": _DESCRIPTIONS[c]} for c in codes}


def header_docs(headers: dict[str, str]) -> dict[str, dict]:
    """An OpenAPI response's ``headers``: each name with its description, a string."""
    return {k: {"description": v, "schema": {"type": "string"}} for k, v in headers.items()}
