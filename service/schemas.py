"""Pydantic models of the HTTP contract."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, field_validator,
                      model_validator)

Structure = Literal["array", "octree", "k3tree"]
Mode = Literal["shaded", "depth", "normals", "jumps"]
STRUCTURES: tuple[str, ...] = ("array", "octree", "k3tree")

MIN_RESOLUTION = 16
MAX_RESOLUTION = 2048
DEFAULT_RESOLUTION = 256
MAX_SIDE = 4096
MAX_PIXELS = 4 * 1024 * 1024  # "4 Mpixel": 2048x2048 is the largest square frame


class ErrorResponse(BaseModel):
    detail: str = Field(description="what was wrong, naming the offending field")
    errors: list[dict[str, Any]] | None = Field(
        default=None, description="for parameter errors: each one with its `loc`, `msg` and `type`"
    )


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str


class MeshInfo(BaseModel):
    id: str = Field(description="content hash prefix for uploads, file stem for built-ins")
    name: str
    triangles: int
    degenerate_triangles: int = Field(description="zero-area triangles kept in the mesh")
    bounds: list[list[float]] = Field(description="[[xmin,ymin,zmin],[xmax,ymax,zmax]] in the mesh's own coordinates")
    bytes: int = Field(description="size of the stored file")
    sha256: str
    builtin: bool
    format: str | None = Field(
        description="file format named by the upload's file name or content type (stl, obj, ply, off, glb); "
                    "null when the engine told it from the bytes"
    )
    created: str | None = Field(default=None, description="upload time (UTC, ISO 8601); null for built-ins")


def parse_vec3(value: Any) -> Any:
    """``"x,y,z"`` (or a sequence of three numbers) -> a tuple of three finite floats."""
    if value is None:
        return None
    if isinstance(value, str):
        parts = [p.strip() for p in value.split(",")]
    elif isinstance(value, (list, tuple)):
        parts = list(value)
    else:
        raise ValueError("expected x,y,z: three comma-separated numbers")
    if len(parts) != 3:
        raise ValueError(f"expected x,y,z: three comma-separated numbers, got {len(parts)} values")
    try:
        out = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        raise ValueError("expected x,y,z: three comma-separated numbers") from None
    if not all(math.isfinite(v) for v in out):
        raise ValueError("coordinates must be finite numbers (no nan or inf)")
    return out


Vec3 = Annotated[tuple[float, float, float], BeforeValidator(parse_vec3)]


def _nonzero(v: tuple[float, float, float]) -> tuple[float, float, float]:
    if not any(v):
        raise ValueError("must not be 0,0,0: a direction needs a length")
    return v


#: A direction ``x,y,z`` (need not be unit length, must not be zero).
Direction = Annotated[tuple[float, float, float], BeforeValidator(parse_vec3), AfterValidator(_nonzero)]


def parse_rgb(value: Any) -> Any:
    """``"r,g,b"`` (or a sequence of three numbers) -> a tuple of three integers in 0..255."""
    if value is None:
        return None
    msg = "expected r,g,b: three integers from 0 to 255"
    if isinstance(value, str):
        parts = [p.strip() for p in value.split(",")]
    elif isinstance(value, (list, tuple)):
        parts = list(value)
    else:
        raise ValueError(msg)
    if len(parts) != 3 or any(isinstance(p, bool) for p in parts):
        raise ValueError(f"{msg}, got {len(parts)} values" if len(parts) != 3 else msg)
    try:
        out = [float(p) for p in parts]
    except (TypeError, ValueError):
        raise ValueError(msg) from None
    if not all(math.isfinite(v) and v.is_integer() and 0 <= v <= 255 for v in out):
        raise ValueError(f"{msg}, got {','.join(str(p) for p in parts)}")
    return tuple(int(v) for v in out)


#: A colour ``r,g,b``, each an integer 0..255.
RGB = Annotated[tuple[int, int, int], BeforeValidator(parse_rgb)]


class FrameParams(BaseModel):
    """Everything that picks a frame: structure, grid resolution, camera and mode.

    The GET routes fill it from the query string (``service.deps.frame_params``);
    a JSON body can be validated into it directly. Vectors accept ``"x,y,z"``
    strings or lists of three numbers.
    """

    model_config = ConfigDict(extra="forbid")

    structure: Structure = Field(default="k3tree", description="structure to cast through")
    resolution: int = Field(
        default=DEFAULT_RESOLUTION,
        description=f"voxel grid resolution: a power of two from {MIN_RESOLUTION} to {MAX_RESOLUTION}",
    )
    width: int = Field(default=640, ge=1, le=MAX_SIDE,
                       description="frame width in pixels (width*height at most 4 Mpixel)")
    height: int = Field(default=480, ge=1, le=MAX_SIDE,
                        description="frame height in pixels (width*height at most 4 Mpixel)")
    eye: Vec3 | None = Field(
        default=None,
        description="camera position [x, y, z] in the mesh's own coordinates; default: a diagonal view "
                    "framing the mesh",
    )
    target: Vec3 | None = Field(
        default=None, description="point the camera looks at, [x, y, z]; default: the centre of the mesh's bounds"
    )
    up: Vec3 | None = Field(
        default=None, description="camera up vector [x, y, z], not parallel to the view direction; default [0, 1, 0]"
    )
    fov: float = Field(default=60.0, gt=1.0, lt=179.0, description="vertical field of view in degrees, 1 < fov < 179")
    mode: Mode = Field(
        default="shaded",
        description="`shaded` (the scene's lights and effects), `depth` (grey by distance), `normals` (normal as "
                    "colour), `jumps` (heatmap of traversal steps per ray); only `shaded` casts secondary rays",
    )

    @field_validator("resolution")
    @classmethod
    def _power_of_two(cls, v: int) -> int:
        if v < MIN_RESOLUTION or v > MAX_RESOLUTION or v & (v - 1):
            raise ValueError(
                f"must be a power of two from {MIN_RESOLUTION} to {MAX_RESOLUTION}, got {v}"
            )
        return v

    @model_validator(mode="after")
    def _pixels(self) -> "FrameParams":
        if self.width * self.height > MAX_PIXELS:
            raise ValueError(
                f"width, height: {self.width}x{self.height} is {self.width * self.height} pixels, "
                f"at most {MAX_PIXELS} (4 Mpixel)"
            )
        return self


MAX_AO_SAMPLES = 256
MAX_LIGHTS = 16
DEFAULT_AMBIENT = 0.15
DEFAULT_AO_RADIUS = 8.0
DEFAULT_BACKGROUND = (255, 255, 255)
DEFAULT_COLOR = (200, 200, 210)


class LightSpec(BaseModel):
    """One light of a scene: directional (``direction``) or a point light (``position``)."""

    model_config = ConfigDict(extra="forbid")

    direction: Direction | None = Field(
        default=None,
        description="directional light: the direction its light travels, [x, y, z] in the mesh's coordinates "
                    "(e.g. [0, -1, 0] shines straight down -y); any non-zero length",
    )
    position: Vec3 | None = Field(
        default=None, description="point light: its position [x, y, z] in the mesh's own coordinates"
    )
    intensity: float = Field(default=1.0, ge=0.0, le=1e6, allow_inf_nan=False,
                             description="scale of the light's Lambert term, >= 0")
    shadows: bool = Field(default=False, description="cast a shadow ray per lit hit pixel towards this light")

    @model_validator(mode="after")
    def _one_kind(self) -> "LightSpec":
        if self.direction is not None and self.position is not None:
            raise ValueError("direction, position: a light has one or the other, not both")
        return self


class SceneParams(BaseModel):
    """Lights and effects of a `shaded` frame. Every effect is off unless asked for."""

    model_config = ConfigDict(extra="forbid")

    lights: list[LightSpec] | None = Field(
        default=None, max_length=MAX_LIGHTS,
        description=f"at most {MAX_LIGHTS} lights; null or left out: the engine's default headlight (a light "
                    "along the view direction); []: no lights, ambient only. A light with neither `direction` "
                    "nor `position` is a headlight",
    )
    ambient: float = Field(default=DEFAULT_AMBIENT, ge=0.0, le=1.0, allow_inf_nan=False,
                           description="constant light term, 0..1")
    ao: int = Field(default=0, ge=0, le=MAX_AO_SAMPLES,
                    description=f"ambient-occlusion rays per hit pixel, 0..{MAX_AO_SAMPLES}; 0 = off "
                                "(AO also needs ambient > 0)")
    ao_radius: float = Field(default=DEFAULT_AO_RADIUS, gt=0.0, le=1e6, allow_inf_nan=False,
                             description="how far an AO ray looks for an occluder, in voxels (> 0)")
    smooth: bool = Field(default=True, description="true: stored per-voxel normals; false: the face the ray "
                                                   "entered through (blocky look)")
    fog: float | None = Field(default=None, ge=0.0, le=1e6, allow_inf_nan=False,
                              description="fog density (>= 0): a hit at distance d keeps exp(-fog * d / grid size) of "
                                          "its colour and fades to the background colour; null or left out = no fog")
    background: RGB = Field(default=DEFAULT_BACKGROUND,
                            description="colour [r, g, b] (0..255) of pixels that hit nothing, and of the fog")
    color: RGB = Field(default=DEFAULT_COLOR, description="albedo [r, g, b] (0..255) of the model")

    def shadow_lights(self) -> int:
        return sum(1 for light in self.lights or () if light.shadows)


class FrameRequest(SceneParams, FrameParams):
    """The body of ``POST /meshes/{id}/frame``: the camera fields of the GET query (vectors as
    lists of three numbers) and the scene, as one flat JSON object. Every field is optional."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{
                "structure": "k3tree", "resolution": 128, "width": 320, "height": 240,
                "lights": [{"direction": [-1, -2, -1], "shadows": True},
                           {"position": [0.3, 0.4, 0.3], "intensity": 0.5}],
                "ambient": 0.2, "ao": 8, "ao_radius": 6, "smooth": True, "fog": 0.5,
                "background": [255, 255, 255], "color": [200, 200, 210],
            }]
        },
    )

    def camera(self) -> FrameParams:
        return FrameParams(**{k: getattr(self, k) for k in FrameParams.model_fields})

    def scene(self) -> SceneParams:
        return SceneParams(**{k: getattr(self, k) for k in SceneParams.model_fields})


class CameraInfo(BaseModel):
    eye: list[float]
    target: list[float]
    up: list[float]
    fov: float
    width: int
    height: int


class JumpStats(BaseModel):
    mean: float = Field(description="mean traversal steps per ray")
    max: int = Field(description="most traversal steps of one ray")
    p: float = Field(description="share of the rays that enter the grid's bounding box (aabb_rays / rays)")
    rays: int = Field(description="camera rays cast")


class StructureStats(BaseModel):
    model_config = ConfigDict(extra="allow")

    structure: str
    resolution: int
    voxels: int
    memory_bytes: int
    attribute_bytes: int
    internal_nodes: int
    levels: int
    dimensionality: list[float]
    dimensionality_mean: float
    bits_per_voxel: float
    build_ms: float | None = Field(default=None, description="time the engine took to build it")
    cached: bool = Field(description="true when the structure was already in memory")
    jumps: JumpStats


class StatsResponse(BaseModel):
    mesh: str
    resolution: int
    voxels: int
    voxelize_ms: float | None = Field(description="time the voxelization took when it was done")
    grid_source: Literal["memory", "disk", "voxelized"] = Field(
        description="where this request found the grid: in memory, persisted on disk, or voxelized now"
    )
    camera: CameraInfo
    structures: dict[str, StructureStats]
