"""voxcast engine: exact voxelization, three voxel structures, exact ray casting, frames."""
from __future__ import annotations

from . import _numba  # noqa: F401  (threading layer set before any parallel kernel)
from .camera import Camera
from .cast import Hits, cast
from .errors import (CameraError, GridError, MeshError, RayError, SceneError, StructureError,
                     VoxcastError)
from .grid import VoxelGrid
from .mesh import Mesh, load_mesh
from .render import MODES, Frame, render
from .scene import Light, Scene
from .structures import KINDS, build, estimate_bytes
from .voxelize import voxelize

__version__ = "0.1.0"

__all__ = ["load_mesh", "Mesh", "voxelize", "VoxelGrid", "build", "estimate_bytes", "KINDS",
           "cast", "Hits", "Camera", "render", "Frame", "MODES", "Scene", "Light", "MeshError", "GridError", "StructureError", "RayError",
           "CameraError", "SceneError", "VoxcastError", "__version__"]
