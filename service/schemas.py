"""Pydantic models of the HTTP contract."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, field_validator, model_validator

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


class FrameParams(BaseModel):
    """Everything that picks a frame: structure, grid resolution, camera and mode.

    The GET routes fill it from the query string (``service.deps.frame_params``);
    a JSON body can be validated into it directly. Vectors accept ``"x,y,z"``
    strings or lists of three numbers.
    """

    model_config = ConfigDict(extra="forbid")

    structure: Structure = "k3tree"
    resolution: int = DEFAULT_RESOLUTION
    width: int = Field(default=640, ge=1, le=MAX_SIDE)
    height: int = Field(default=480, ge=1, le=MAX_SIDE)
    eye: Vec3 | None = None
    target: Vec3 | None = None
    up: Vec3 | None = None
    fov: float = Field(default=60.0, gt=1.0, lt=179.0)
    mode: Mode = "shaded"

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
