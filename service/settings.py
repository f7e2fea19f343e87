"""Service settings, read from ``VOXCAST_*`` environment variables."""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

import engine

from .schemas import MIN_RESOLUTION, is_power_of_two

GiB = 1 << 30
MiB = 1 << 20


def _default_models_dir() -> Path:
    # A checkout (or an editable install) keeps models/ beside service/.
    here = Path(__file__).resolve().parent.parent / "models"
    return here if here.is_dir() else Path("models")


class Settings(BaseSettings):
    """Everything the service reads from its environment.

    ``VOXCAST_DATA``                 data directory (uploads, metadata, persisted grids), default ``./data``
    ``VOXCAST_STORE``                ``s3://bucket/prefix``: keep uploads, metadata and grids in that S3-compatible
                                     bucket instead, shared by every replica (endpoint and credentials from
                                     ``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
                                     ``AWS_DEFAULT_REGION``); ``VOXCAST_DATA`` then holds only uploads in progress.
                                     Unset (the default): the local data directory is the store
    ``VOXCAST_MODELS``               folder of built-in sample meshes, default the repository's ``models/``
    ``VOXCAST_CACHE_BYTES``          in-memory LRU budget for grids and structures, default 2 GiB
    ``VOXCAST_MAX_UPLOAD_BYTES``     largest accepted upload, default 64 MiB (413 above)
    ``VOXCAST_MAX_STRUCTURE_BYTES``  largest structure the service will build, default 1 GiB (422 above)
    ``VOXCAST_MAX_RESOLUTION``       highest grid resolution a request may ask for, default 2048: a power
                                     of two from 16 up to the engine's own limit (``engine.MAX_RESOLUTION``)
    ``VOXCAST_TOKEN``                when set, every route but ``/health`` needs ``Authorization: Bearer <token>``;
                                     set but empty is a startup error (it would silently turn auth off)
    ``VOXCAST_RENDER_PIXELS``        pixels rendered at once across requests (memory bound), default 16 Mi;
                                     a shaded frame counts the secondary rays it may cast too (its AO and
                                     shadow rays: width*height per ray a hit pixel may cast)
    ``VOXCAST_MAX_RAYS``             most rays one frame may cast: primary, shadow and AO together, every
                                     sample counted (``rendering.ray_units``), default 32 Mi (about 4 GB of
                                     working memory at the engine's ~128 bytes a ray; 422 above)
    ``VOXCAST_MAX_TRIANGLES``        most triangles a mesh may have, counted while parsing and before glTF
                                     instancing or OBJ polygons are expanded, default 2 Mi (413 above)
    ``VOXCAST_MAX_VOXELIZE_PAIRS``   most (cell, triangle) candidate pairs one voxelization may visit, as
                                     ``engine.estimate_pairs`` tells before anything is allocated, default
                                     256 Mi (the menger sample at 2048 needs 229 M; 422 above)
    ``VOXCAST_BUILD_MEMORY_BYTES``   memory the builds in flight may hold together: each voxelization's
                                     pairs (``engine.estimate_voxelize_bytes``) and structure
                                     (``engine.estimate_bytes``), default 8 GiB; a build that alone needs more
                                     is a 422, one that must wait for others past the queue a 503
    ``VOXCAST_MAX_BUILDS``           voxelizations and structure builds running at once, default 2
    ``VOXCAST_BUILD_QUEUE``          builds that may wait for a slot (or memory), default 8; beyond, 503
    ``VOXCAST_MAX_RENDERS``          frames and stats rendering at once, default the CPU count; a frame under
                                     ``deadline_ms`` renders with NUMBA_NUM_THREADS / (renders in flight)
                                     Numba threads, at least 1, so that the slots do not oversubscribe the cores
    ``VOXCAST_RENDER_QUEUE``         renders that may wait for a slot, default 64; beyond, 503 with Retry-After
    ``VOXCAST_MAX_BODY_BYTES``       largest request body of every route but the upload (the frame's JSON),
                                     default 64 KiB, checked before the body is read (413 above)
    ``VOXCAST_WARMUP``               compile the engine's kernels in the background at startup, default true
    ``VOXCAST_GC_FREEZE``            move the objects alive at startup and after the warm-up out of the
                                     garbage collector's way (``gc.freeze``: a full collection then walks
                                     what came after, 0.5-3 ms instead of 150-270 ms), default true; false
                                     where the app runs inside another program whose heap is not its own
    """

    model_config = SettingsConfigDict(env_prefix="VOXCAST_", extra="ignore")

    data: Path = Field(default=Path("data"), description="data directory")
    store: str | None = Field(default=None, description="s3://bucket/prefix, or unset for the data directory")
    models: Path = Field(default_factory=_default_models_dir, description="built-in sample meshes")
    cache_bytes: int = Field(default=2 * GiB, ge=0)
    max_upload_bytes: int = Field(default=64 * MiB, ge=1)
    max_structure_bytes: int = Field(default=1 * GiB, ge=1)
    max_resolution: int = 2048
    token: str | None = None
    render_pixels: int = Field(default=16 * MiB, ge=1)
    max_rays: int = Field(default=32 * MiB, ge=1)
    max_triangles: int = Field(default=2 * MiB, ge=1)
    max_voxelize_pairs: int = Field(default=256 * MiB, ge=1)
    build_memory_bytes: int = Field(default=8 * GiB, ge=1)
    max_builds: int = Field(default=2, ge=1)
    build_queue: int = Field(default=8, ge=0)
    max_renders: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=1)
    render_queue: int = Field(default=64, ge=0)
    max_body_bytes: int = Field(default=64 * 1024, ge=1)
    warmup: bool = True
    gc_freeze: bool = True

    @field_validator("store")
    @classmethod
    def _an_s3_url(cls, v: str | None) -> str | None:
        if v is None or not v.strip():
            return None
        bucket = v.removeprefix("s3://").split("/", 1)[0]
        if not v.startswith("s3://") or not bucket:
            raise ValueError(f"must be s3://bucket/prefix (or unset for the local data directory), got {v!r}")
        return v

    @field_validator("token")
    @classmethod
    def _token_not_empty(cls, v: str | None) -> str | None:
        if v is not None and not v.strip():
            raise ValueError("VOXCAST_TOKEN is set but empty: unset it to run without auth, or give a token")
        return v

    @field_validator("max_resolution")
    @classmethod
    def _resolution_the_engine_takes(cls, v: int) -> int:
        if not (is_power_of_two(v) and MIN_RESOLUTION <= v <= engine.MAX_RESOLUTION):
            raise ValueError(f"must be a power of two from {MIN_RESOLUTION} to {engine.MAX_RESOLUTION} "
                             f"(engine.MAX_RESOLUTION), got {v}")
        return v
