"""Pydantic models of the answers (the requests' are :mod:`service.schemas`)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class ErrorResponse(BaseModel):
    detail: str = Field(description="what was wrong, naming the offending field")
    errors: list[dict[str, Any]] | None = Field(
        default=None, description="for parameter errors: each one with its `loc`, `msg` and `type`"
    )


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    engine: Literal["warming", "ready", "cold"] = Field(
        description="warming: the kernels compile in the background (the first requests may wait "
                    "for them); ready: compiled; cold: no warm-up (VOXCAST_WARMUP=false), or it "
                    "failed: each kernel compiles at its first use")
    frames_rendered: int = Field(default=0, description="frames this server process has rendered since it "
                                 "started (a conditional request answered 304 renders none)")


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
        description="file format named by the upload's file name or content type (stl, obj, ply, off, glb, 3mf, zip); "
                    "null when the engine told it from the bytes"
    )
    created: str | None = Field(default=None, description="upload time (UTC, ISO 8601); null for built-ins")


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
    attribute_bytes: int = Field(description="the normals and what maps a hit to them (the thesis's attribute "
                                             "memory; not the contours)")
    contour_bytes: int = Field(description="the voxels' contours, 2 bytes a voxel: what a contour frame reads "
                                           "beside the normals; 0 for a structure without them (a level's)")
    internal_nodes: int
    levels: int
    dimensionality: list[float]
    dimensionality_mean: float
    bits_per_voxel: float
    build_ms: float | None = Field(default=None, description="time the engine took to build it")
    cached: bool = Field(description="true when the structure was already in memory")
    jumps: JumpStats


GridSource = Literal["memory", "disk", "store", "level", "voxelized"]


class LevelStats(BaseModel):
    resolution: int
    voxels: int
    grid_source: GridSource = Field(description="where the level's grid came from (as `grid_source`)")
    structures: dict[str, StructureStats]


class StatsResponse(BaseModel):
    mesh: str
    resolution: int
    voxels: int
    voxelize_ms: float | None = Field(description="time the voxelization took when it was done (for a grid that "
                                                  "is a level of a finer one: the coarsening)")
    grid_source: GridSource = Field(
        description="where this request found the grid: in memory, persisted on disk, in the shared "
                    "object store (VOXCAST_STORE), coarsened from a finer grid of the mesh (`level`: exact, "
                    "no voxelization), or voxelized now"
    )
    camera: CameraInfo
    structures: dict[str, StructureStats]
    levels: list[LevelStats] | None = Field(
        default=None, description="with `levels=true`: every level of the one build at `resolution`, from "
                                  "`resolution / 2` down to the least resolution (16), each structure's stats and jumps through the same "
                                  "camera (the thesis's table from one structure); null otherwise")
