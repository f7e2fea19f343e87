"""voxcast engine: exact voxelization, voxel structures, exact ray casting, frames."""
from __future__ import annotations

from . import _numba  # noqa: F401  (threading layer set before any parallel kernel)
from .camera import SAMPLE_PATTERNS, Camera
from .coarse import light_views_bytes
from .contour import SURFACES
from .cast import Hits, cast, cast_grid, grid_rays
from .effects import MAX_AO_BLUR, PASSES, RAY_KINDS, RAY_TITLES, SECONDARY_ORIGINS, Pass
from .errors import (CameraError, GridError, MeshError, MeshTooLarge, RayError, SceneError, StructureError,
                     SurfaceError, VoxcastError)
from .grid import MAX_RESOLUTION, VoxelGrid
from .memory import retain_freed_memory
from .mesh import Mesh, load_mesh
from .png import DEFAULT_QUALITY, LOSSY_FORMATS
from .render import MODES, Frame, cast_camera, render
from .scene import MAX_AO_SAMPLES, SCENE_PARAMS, Light, Scene
from .structures import KINDS, Structure, Variant, build, estimate_bytes, register, variant, variants
from .voxelize import estimate_pairs, estimate_voxelize_bytes, grid_transform, voxelize
from .warmup import warm_up

__version__ = "0.1.0"

__all__ = ["load_mesh", "Mesh", "voxelize", "estimate_pairs", "estimate_voxelize_bytes", "grid_transform", "VoxelGrid", "MAX_RESOLUTION", "build",
           "estimate_bytes", "KINDS", "Structure", "Variant", "variants", "variant", "register",
           "cast", "cast_camera", "cast_grid", "grid_rays", "Hits", "Camera", "render", "Frame", "MODES", "SURFACES", "Scene", "Light",
           "SCENE_PARAMS", "MAX_AO_SAMPLES", "MAX_AO_BLUR", "SECONDARY_ORIGINS", "SAMPLE_PATTERNS", "PASSES", "Pass", "RAY_KINDS", "RAY_TITLES", "warm_up", "retain_freed_memory", "light_views_bytes",
           "MeshError", "MeshTooLarge", "GridError", "StructureError", "RayError", "CameraError", "SceneError",
           "SurfaceError", "VoxcastError", "__version__", "DEFAULT_QUALITY", "LOSSY_FORMATS"]
