"""Mesh loading: bytes, paths or file objects -> a flat (n, 3, 3) float64 triangle array.

Binary STL is parsed here with NumPy (it is the common case and the one whose damage we
must diagnose: a count field that disagrees with the length). ASCII STL and every other
format trimesh reads (OBJ, PLY, OFF, GLB...) go through trimesh with ``process=False`` so
that no triangle is merged or dropped: zero-area slivers are kept and counted.
"""
from __future__ import annotations

import io
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import MeshError

_STL_RECORD = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
_EXT_TYPES = {".stl": "stl", ".obj": "obj", ".ply": "ply", ".off": "off", ".glb": "glb",
              ".gltf": "gltf"}


@dataclass(frozen=True)
class Mesh:
    """A triangle soup. ``triangles`` is (n, 3, 3) float64; ``bounds`` is [[min], [max]]."""

    triangles: np.ndarray
    name: str = "mesh"
    degenerate_triangles: int = 0
    bounds: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        tri = self.triangles
        object.__setattr__(self, "bounds", np.stack([tri.min(axis=(0, 1)), tri.max(axis=(0, 1))]))

    def __len__(self) -> int:
        return int(self.triangles.shape[0])


def _read_source(source) -> tuple[bytes, str | None, str]:
    """Return (data, file type guessed from a name, display name)."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        return bytes(source), None, "mesh"
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        try:
            with open(path, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise MeshError(f"cannot read mesh file {path!r}: {exc.strerror or exc}") from None
        stem, ext = os.path.splitext(os.path.basename(path))
        return data, _EXT_TYPES.get(ext.lower()), stem
    if hasattr(source, "read"):
        data = source.read()
        if isinstance(data, str):
            raise MeshError("mesh file objects must be opened in binary mode")
        name = getattr(source, "name", None)
        ftype, stem = None, "mesh"
        if isinstance(name, str):
            stem, ext = os.path.splitext(os.path.basename(name))
            ftype = _EXT_TYPES.get(ext.lower())
        return bytes(data), ftype, stem
    raise MeshError(f"cannot load a mesh from a {type(source).__name__}; "
                    "give a path, bytes or a binary file object")


def _binary_stl_expected(data: bytes) -> int | None:
    """Byte length a binary STL with this header's triangle count must have (None if too short)."""
    if len(data) < 84:
        return None
    count = int.from_bytes(data[80:84], "little")
    return 84 + 50 * count


def _looks_ascii_stl(data: bytes) -> bool:
    head = data[:1024].lstrip()
    if not head[:5].lower() == b"solid":
        return False
    # A binary STL may start with "solid" too; ASCII has the keyword "facet" or "endsolid"
    # and no NUL bytes, and a binary one's count field matches its length.
    expected = _binary_stl_expected(data)
    if expected is not None and expected == len(data) and len(data) > 84:
        return False
    return b"\x00" not in head and (b"facet" in data[:4096].lower() or b"endsolid" in data.lower())


def _sniff_type(data: bytes) -> str:
    head = data[:512].lstrip()
    low = head.lower()
    if low.startswith(b"solid"):
        return "stl"
    if data[:4] == b"glTF":
        return "glb"
    if low.startswith(b"ply"):
        return "ply"
    if low.startswith(b"off") or low.startswith(b"coff") or low.startswith(b"noff"):
        return "off"
    text_like = b"\x00" not in data[:512]
    if text_like and (b"\nv " in b"\n" + data[:65536] or low.startswith(b"#")):
        return "obj"
    return "stl"


def _parse_binary_stl(data: bytes) -> np.ndarray:
    expected = _binary_stl_expected(data)
    if expected is None:
        raise MeshError(f"not a mesh: {len(data)} bytes is too short for a binary STL "
                        "(an 80-byte header and a 4-byte triangle count) and it is not ASCII STL")
    count = (expected - 84) // 50
    if count == 0:
        raise MeshError("the STL has no triangles (its triangle count is 0)")
    if len(data) < expected:
        raise MeshError(f"truncated binary STL: the header says {count} triangles "
                        f"({expected} bytes) but the file has {len(data)} bytes")
    records = np.frombuffer(data, dtype=_STL_RECORD, count=count, offset=84)
    return records["v"].astype(np.float64)


def _parse_with_trimesh(data: bytes, ftype: str) -> np.ndarray:
    import trimesh

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=ftype, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for bad input
        raise MeshError(f"could not parse the file as {ftype.upper()}: {exc}") from None
    faces = getattr(loaded, "faces", None)
    vertices = getattr(loaded, "vertices", None)
    if faces is None or vertices is None or len(faces) == 0:
        raise MeshError(f"the {ftype.upper()} file has no triangles")
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"the {ftype.upper()} file does not hold triangles")
    return vertices[faces]


def load_mesh(source, name: str | None = None) -> Mesh:
    """Load a triangle mesh from a path, bytes or a binary file object.

    Raises :class:`MeshError` for empty input, no triangles, truncated binary STL,
    NaN/inf coordinates and meshes whose every triangle has zero area.
    Cost: O(n) time and memory in the number of triangles.
    """
    data, ftype, stem = _read_source(source)
    if not data or not data.strip():
        raise MeshError("the mesh file is empty")
    ftype = ftype or _sniff_type(data)
    if ftype == "stl":
        triangles = (_parse_with_trimesh(data, "stl") if _looks_ascii_stl(data)
                     else _parse_binary_stl(data))
    else:
        triangles = _parse_with_trimesh(data, ftype)
    if triangles.shape[0] == 0:
        raise MeshError("the mesh has no triangles")
    bad = ~np.isfinite(triangles).all(axis=(1, 2))
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise MeshError(f"the mesh has {int(bad.sum())} triangles with NaN or infinite "
                        f"coordinates (first: triangle {first})")
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    degenerate = int(np.count_nonzero(~cross.any(axis=1)))
    if degenerate == triangles.shape[0]:
        raise MeshError(f"all {degenerate} triangles of the mesh have zero area")
    return Mesh(np.ascontiguousarray(triangles), name=name or stem, degenerate_triangles=degenerate)
