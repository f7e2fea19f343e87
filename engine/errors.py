"""Errors the engine raises. All are ValueError subclasses, so callers can catch one type."""


class VoxcastError(ValueError):
    """Base class of every input error the engine reports."""


class MeshError(VoxcastError):
    """The input is not a usable triangle mesh (empty, truncated, non-finite, no triangles...)."""


class GridError(VoxcastError):
    """Bad voxel coordinates or resolution."""


class StructureError(VoxcastError):
    """Unknown structure, bad option, or a structure that would exceed the memory limit."""


class SurfaceError(VoxcastError):
    """An unknown surface, or ``surface="contour"`` of a structure whose grid has no contours."""


class RayError(VoxcastError):
    """A ray with a zero, NaN or infinite direction, or a non-finite origin."""


class CameraError(VoxcastError):
    """A camera that cannot form an image (eye == target, up parallel to the view, bad fov...)."""


class SceneError(VoxcastError):
    """A scene (lights, effects) with values out of range."""


class MeshTooLarge(MeshError):
    """A mesh with more triangles than the caller allows (found before they are expanded)."""

    def __init__(self, triangles: int, limit: int, how: str):
        counted = f" ({how})" if how else ""
        super().__init__(f"the mesh has {triangles} triangles{counted}, over the limit of {limit}")
        self.triangles = triangles
        self.limit = limit
