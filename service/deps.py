"""FastAPI dependencies: state access, auth, id lookup (404) and frame query parsing."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import TypeAdapter, ValidationError

from .pipeline import Pipeline
from .rendering import PixelBudget
from .schemas import (
    DEFAULT_AMBIENT,
    DEFAULT_AO_RADIUS,
    DEFAULT_RESOLUTION,
    MAX_AO_SAMPLES,
    MAX_LIGHTS,
    MAX_RESOLUTION,
    MAX_SIDE,
    MIN_RESOLUTION,
    Direction,
    FrameParams,
    LightSpec,
    Mode,
    SceneParams,
    Structure,
    Vec3,
)
from .settings import Settings
from .store import MeshRecord, MeshStore


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> MeshStore:
    return request.app.state.store


def get_pipeline(request: Request) -> Pipeline:
    return request.app.state.pipeline


def get_budget(request: Request) -> PixelBudget:
    return request.app.state.render_budget


_bearer = HTTPBearer(auto_error=False, description="needed only when the server runs with VOXCAST_TOKEN set")


def require_token(
    settings: Annotated[Settings, Depends(get_settings)],
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    if not settings.token:
        return
    if credentials is None or not hmac.compare_digest(
        credentials.credentials.encode(), settings.token.encode()
    ):
        raise HTTPException(
            status_code=401,
            detail="Authorization: missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


def require_json(request: Request) -> None:
    """A JSON body (``Content-Type: application/json`` or ``application/*+json``); 415 otherwise."""
    ctype = request.headers.get("content-type") or ""
    media = ctype.split(";", 1)[0].strip().lower()
    if media != "application/json" and not (media.startswith("application/") and media.endswith("+json")):
        raise HTTPException(
            status_code=415,
            detail=f"Content-Type: expected application/json, got {media!r}" if media
                   else "Content-Type: missing, expected application/json",
        )


def mesh_record(
    mesh_id: Annotated[str, Path(description="mesh id: a built-in's file stem (e.g. `bunny`) or an upload's id")],
    store: Annotated[MeshStore, Depends(get_store)],
) -> MeshRecord:
    record = store.get(mesh_id)
    if record is None:
        raise HTTPException(status_code=404, detail=f"mesh_id: no mesh with id {mesh_id!r}")
    return record


def _errors(exc: ValidationError, *where: str | int) -> list[dict]:
    return [
        {**err, "loc": (*where, *err["loc"])}
        for err in exc.errors(include_url=False, include_context=False, include_input=False)
    ]


def validation_error(exc: ValidationError, where: str = "query") -> RequestValidationError:
    """A pydantic error on a params model, as FastAPI's own 422 (loc prefixed by ``where``)."""
    return RequestValidationError(_errors(exc, where))


def frame_params(
    structure: Annotated[Structure, Query(description="structure to cast through")] = "k3tree",
    resolution: Annotated[
        int,
        Query(
            ge=MIN_RESOLUTION,
            le=MAX_RESOLUTION,
            description=f"voxel grid resolution: a power of two from {MIN_RESOLUTION} to {MAX_RESOLUTION}",
        ),
    ] = DEFAULT_RESOLUTION,
    width: Annotated[int, Query(ge=1, le=MAX_SIDE, description="frame width in pixels (width*height at most 4 Mpixel)")] = 640,
    height: Annotated[int, Query(ge=1, le=MAX_SIDE, description="frame height in pixels (width*height at most 4 Mpixel)")] = 480,
    eye: Annotated[
        str | None,
        Query(description="camera position `x,y,z` in the mesh's own coordinates; default: a diagonal view framing the mesh",
              examples=["0.3,0.2,0.3"]),
    ] = None,
    target: Annotated[
        str | None,
        Query(description="point the camera looks at, `x,y,z`; default: the centre of the mesh's bounds"),
    ] = None,
    up: Annotated[
        str | None,
        Query(description="camera up vector `x,y,z`, not parallel to the view direction; default `0,1,0`"),
    ] = None,
    fov: Annotated[float, Query(gt=1.0, lt=179.0, description="vertical field of view in degrees, 1 < fov < 179")] = 60.0,
    mode: Annotated[
        Mode,
        Query(description="`shaded` (the scene's lights and effects: Lambert headlight by default), `depth` "
                          "(grey by distance), `normals` (normal as colour), `jumps` (heatmap of traversal steps "
                          "per ray); only `shaded` casts secondary rays"),
    ] = "shaded",
) -> FrameParams:
    try:
        return FrameParams(
            structure=structure, resolution=resolution, width=width, height=height,
            eye=eye, target=target, up=up, fov=fov, mode=mode,
        )
    except ValidationError as e:
        raise validation_error(e) from None


_DIRECTION = TypeAdapter(Direction)
_POSITION = TypeAdapter(Vec3)


def _scene_doc(name: str) -> str:
    return SceneParams.model_fields[name].description or ""


def scene_params(
    light: Annotated[
        list[str] | None,
        Query(description="a directional light `x,y,z`: the direction its light travels (not zero), in the "
                          "mesh's own coordinates; repeat for several lights. With neither `light` nor "
                          "`point_light`: the engine's default headlight (along the view direction)",
              examples=["-1,-2,-1"]),
    ] = None,
    point_light: Annotated[
        list[str] | None,
        Query(description="a point light at `x,y,z` in the mesh's own coordinates; repeatable "
                          f"(at most {MAX_LIGHTS} lights in all)", examples=["0.3,0.5,0.3"]),
    ] = None,
    shadows: Annotated[
        bool,
        Query(description="`true`: every light given casts shadows (one shadow ray per lit hit pixel and "
                          "light); with no light given, the default headlight does"),
    ] = False,
    ao: Annotated[int, Query(ge=0, le=MAX_AO_SAMPLES, description=_scene_doc("ao"))] = 0,
    ao_radius: Annotated[
        float, Query(gt=0.0, le=1e6, allow_inf_nan=False, description=_scene_doc("ao_radius"))
    ] = DEFAULT_AO_RADIUS,
    smooth: Annotated[bool, Query(description=_scene_doc("smooth"))] = True,
    fog: Annotated[
        float | None,
        Query(ge=0.0, le=1e6, allow_inf_nan=False,
              description=_scene_doc("fog").replace("null or left out", "left out")),
    ] = None,
    background: Annotated[
        str | None,
        Query(description="`r,g,b` (integers 0..255) of pixels that hit nothing, and of the fog; "
                          "default `255,255,255`", examples=["255,255,255"]),
    ] = None,
    color: Annotated[
        str | None,
        Query(description="albedo `r,g,b` (integers 0..255) of the model; default `200,200,210`",
              examples=["200,200,210"]),
    ] = None,
    ambient: Annotated[
        float, Query(ge=0.0, le=1.0, allow_inf_nan=False, description=_scene_doc("ambient"))
    ] = DEFAULT_AMBIENT,
) -> SceneParams:
    """The scene of a GET frame, from the query string; a 422 names each bad field."""
    errors: list[dict] = []
    lights: list[LightSpec] = []
    for name, values, adapter, key in (("light", light, _DIRECTION, "direction"),
                                       ("point_light", point_light, _POSITION, "position")):
        for i, value in enumerate(values or ()):
            try:
                lights.append(LightSpec(**{key: adapter.validate_python(value)}, shadows=shadows))
            except ValidationError as e:
                errors += _errors(e, "query", name, i)
    if len(light or ()) + len(point_light or ()) > MAX_LIGHTS:
        errors.append({"loc": ("query", "light"), "type": "too_long",
                       "msg": f"at most {MAX_LIGHTS} lights (light and point_light together)"})
    if not light and not point_light and shadows:
        lights.append(LightSpec(shadows=True))  # the default headlight, with shadows
    fields = {"ambient": ambient, "ao": ao, "ao_radius": ao_radius, "smooth": smooth, "fog": fog}
    for name, value in (("background", background), ("color", color)):
        if value is not None:
            fields[name] = value
    try:
        scene = SceneParams(lights=lights[:MAX_LIGHTS] or None, **fields)
    except ValidationError as e:
        errors += _errors(e, "query")
    if errors:
        raise RequestValidationError(errors)
    return scene
