"""Mesh loading: bytes, paths or file objects -> a flat (n, 3, 3) float64 triangle array.

Binary STL is parsed here with NumPy (it is the common case and the one whose damage we
must diagnose: a count field that disagrees with the length). ASCII STL and every other
format trimesh reads (OBJ, PLY, OFF, GLB...) go through trimesh with ``process=False`` so
that no triangle is merged or dropped: zero-area slivers are kept and counted. A ZIP (told
by its magic bytes, or ``.3mf`` / ``.zip``) is a 3MF when it has a ``.model`` part, else a
multi-part glTF (one ``.gltf`` and the buffers it names); its unpacked size is bounded
(``MAX_UNZIPPED_BYTES``) from its directory before anything is inflated, and its triangles
are counted from the model XML or the glTF accessors before trimesh builds the mesh.
"""
from __future__ import annotations

import io
import json
import os
import posixpath
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from urllib.parse import unquote
from xml.etree import ElementTree

import numpy as np

from .errors import MeshError, MeshTooLarge

_STL_RECORD = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
#: How far into a PLY or OFF file its header's face count is looked for (beyond, parsing counts).
_HEADER_MAX = 1 << 16
_EXT_TYPES = {".stl": "stl", ".obj": "obj", ".ply": "ply", ".off": "off", ".glb": "glb",
              ".gltf": "gltf", ".3mf": "3mf", ".zip": "zip"}
#: ZIP archives (a 3MF, a zipped .gltf + .bin) may unpack to at most this many bytes in all,
#: checked on the archive's directory before a byte is inflated (a zip bomb is refused unread)
MAX_UNZIPPED_BYTES = 256 << 20
_ZIP_MAGIC = b"PK\x03\x04"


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
    if data[:4] == _ZIP_MAGIC:  # a 3MF or a zipped glTF: _zip_kind tells which from its entries
        return "zip"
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


def _gltf_json(data: bytes, ftype: str) -> dict | None:
    """The JSON document of a GLB (its first chunk) or a glTF file; None when there is none to read."""
    try:
        if ftype == "glb":
            length, kind = struct.unpack_from("<II", data, 12)
            if kind != 0x4E4F534A:  # b"JSON"
                return None
            doc = json.loads(data[20:20 + length])
        else:
            doc = json.loads(data)
    except (struct.error, ValueError, UnicodeDecodeError):
        return None  # not readable as glTF: the parser says why
    return doc if isinstance(doc, dict) else None


def _gltf_triangles(doc: dict) -> int:
    """Triangles of a glTF scene graph once every node's mesh is instanced, computed from the
    accessors' counts without expanding anything: a node's triangles are its mesh's plus its
    children's, memoised, so a graph of many nodes sharing one mesh costs O(nodes)."""
    try:
        accessors = doc.get("accessors", [])
        mesh_tris = []
        for mesh in doc.get("meshes", []):
            total = 0
            for prim in mesh.get("primitives", []):
                index = prim.get("indices", prim.get("attributes", {}).get("POSITION"))
                count = int(accessors[index]["count"]) if index is not None else 0
                mode = prim.get("mode", 4)
                total += count // 3 if mode == 4 else max(count - 2, 0) if mode in (5, 6) else 0
            mesh_tris.append(total)
        nodes = doc.get("nodes", [])
        memo: dict[int, int] = {}
        visiting: set[int] = set()

        def node_tris(i: int) -> int:
            if i in memo:
                return memo[i]
            if i in visiting:
                raise MeshError("the glTF node graph has a cycle")
            visiting.add(i)
            node = nodes[i]
            own = mesh_tris[node["mesh"]] if "mesh" in node else 0
            memo[i] = own + sum(node_tris(c) for c in node.get("children", []))
            visiting.discard(i)
            return memo[i]

        scenes = doc.get("scenes") or []
        if scenes:
            roots = [r for scene in scenes for r in scene.get("nodes", [])]
        else:
            children = {c for node in nodes for c in node.get("children", [])}
            roots = [i for i in range(len(nodes)) if i not in children]
        return sum(node_tris(r) for r in roots)
    except (LookupError, TypeError, ValueError, AttributeError, RecursionError) as exc:
        if isinstance(exc, MeshError):
            raise
        raise MeshError(f"malformed glTF document: {type(exc).__name__}: {exc}") from None


def _open_zip(data: bytes) -> zipfile.ZipFile:
    """The archive, its directory read and its unpacked size checked against MAX_UNZIPPED_BYTES
    (ZipFile reads an entry up to its directory's size at most, so the check bounds the inflating)."""
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
        infos = zf.infolist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, EOFError, OSError) as exc:
        raise MeshError(f"not a readable ZIP archive (a 3MF or a zipped glTF is one): {exc}") from None
    total = sum(i.file_size for i in infos)
    if total > MAX_UNZIPPED_BYTES:
        raise MeshError(f"the ZIP archive unpacks to {total} bytes, over the limit of {MAX_UNZIPPED_BYTES}; "
                        "nothing of it was unpacked")
    return zf


def _zip_read(zf: zipfile.ZipFile, name: str) -> bytes:
    try:
        return zf.read(name)
    except KeyError:
        raise MeshError(f"the ZIP archive has no entry {name!r}") from None
    except (zipfile.BadZipFile, zlib.error, ValueError, EOFError, OSError, NotImplementedError) as exc:
        raise MeshError(f"corrupt ZIP entry {name!r}: {exc}") from None


def _zip_kind(zf: zipfile.ZipFile) -> str:
    """``3mf`` for an archive with a 3D model part, ``gltf`` for one with a single .gltf file."""
    names = [n for n in zf.namelist() if not n.endswith("/")]
    if any(n.lower().endswith(".model") for n in names):
        return "3mf"
    gltfs = [n for n in names if n.lower().endswith(".gltf")]
    if len(gltfs) == 1:
        return "gltf"
    if gltfs:
        raise MeshError(f"the ZIP archive holds {len(gltfs)} .gltf files, expected one: {', '.join(gltfs[:5])}")
    raise MeshError("the ZIP archive holds neither a 3MF model (a .model part) nor a .gltf file")


def _3mf_models(zf: zipfile.ZipFile) -> list[str]:
    """The archive's model parts, the root one (3D/3dmodel.model by convention) first."""
    models = [n for n in zf.namelist() if n.lower().endswith(".model")]
    models.sort(key=lambda n: (n.lstrip("/").lower() != "3d/3dmodel.model", n))
    return models


def _3mf_triangles(zf: zipfile.ZipFile) -> int:
    """Triangles of a 3MF once its build items and components are instanced, read from the
    model XML (streamed, each element dropped once read) without building any mesh: an
    object's triangles are its mesh's plus its components', memoised (O(objects + items))."""
    own: dict[str, int] = {}
    parts: dict[str, list[str]] = {}
    items: list[str] = []
    for k, name in enumerate(_3mf_models(zf)):
        try:
            with zf.open(name) as fh:
                obj = None
                for event, el in ElementTree.iterparse(fh, events=("start", "end")):
                    tag = el.tag.rsplit("}", 1)[-1]
                    if event == "start":
                        if tag == "object":
                            obj = el.get("id")
                            own.setdefault(obj, 0)
                            parts.setdefault(obj, [])
                        continue
                    if tag == "triangle" and obj is not None:
                        own[obj] += 1
                    elif tag == "component" and obj is not None:
                        parts[obj].append(el.get("objectid"))
                    elif tag == "item" and k == 0:
                        items.append(el.get("objectid"))
                    elif tag == "object":
                        obj = None
                    el.clear()
        except ElementTree.ParseError as exc:
            raise MeshError(f"malformed 3MF model XML in {name!r}: {exc}") from None
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
            raise MeshError(f"corrupt ZIP entry {name!r}: {exc}") from None
    memo: dict[str, int] = {}
    visiting: set[str] = set()

    def total(i: str) -> int:
        if i in memo:
            return memo[i]
        if i not in own:
            raise MeshError(f"the 3MF refers to object {i!r}, which it does not define")
        if i in visiting:
            raise MeshError("the 3MF's components form a cycle")
        visiting.add(i)
        memo[i] = own[i] + sum(total(c) for c in parts[i])
        visiting.discard(i)
        return memo[i]

    return sum(total(i) for i in (items or own))


def _gltf_zip(zf: zipfile.ZipFile, read: bool = True) -> tuple[bytes, dict, dict[str, bytes]]:
    """(the .gltf file, its JSON, every other entry by its path relative to the .gltf's folder,
    unread: {} without ``read``). Every buffer the document names must be in the archive (or a
    data: URI)."""
    gltf = next(n for n in zf.namelist() if n.lower().endswith(".gltf"))
    text = _zip_read(zf, gltf)
    doc = _gltf_json(text, "gltf")
    if doc is None:
        raise MeshError(f"{gltf!r} in the ZIP archive is not a glTF JSON document")
    base = posixpath.dirname(gltf)
    names = {posixpath.normpath(posixpath.relpath(n, base or ".")): n
             for n in zf.namelist() if n != gltf and not n.endswith("/")}
    for i, buf in enumerate(doc.get("buffers") or []):
        uri = buf.get("uri") if isinstance(buf, dict) else None
        if not isinstance(uri, str) or uri.startswith("data:"):
            continue
        if posixpath.normpath(unquote(uri)) not in names:
            raise MeshError(f"the glTF's buffer {i} ({uri!r}) is missing from the ZIP archive")
    return text, doc, {rel: _zip_read(zf, n) for rel, n in names.items()} if read else {}


def _parse_zip(data: bytes) -> np.ndarray:
    import trimesh

    zf = _open_zip(data)
    if _zip_kind(zf) == "3mf":
        return _parse_with_trimesh(data, "3mf")
    text, _, files = _gltf_zip(zf)
    try:
        loaded = trimesh.load(io.BytesIO(text), file_type="gltf", process=False, force="mesh",
                              resolver=trimesh.resolvers.ZipResolver(files))
    except Exception as exc:  # trimesh raises many types for bad input
        raise MeshError(f"could not parse the zipped glTF: {type(exc).__name__}: {exc}") from None
    return _trimesh_triangles(loaded, "glTF")


def _obj_triangles(data: bytes) -> int:
    """Triangles an OBJ's faces fan into: a face of k corners gives k - 2."""
    total = 0
    for line in data.splitlines():
        if line[:2] in (b"f ", b"f\t"):
            total += max(len(line.split()) - 3, 1)
    return total


def _declared_triangles(data: bytes, ftype: str) -> tuple[int, str]:
    """(triangles the file declares before anything is expanded, how they were counted).

    At least the triangles parsing gives for binary STL, OBJ and glTF; for ASCII STL its
    facets or its vertices in threes, whichever is more (a vertex line holding more than
    three numbers parses into more); for PLY and OFF the header's face count (a polygon
    fans into more). Where parsing can give more, the count is checked again after.
    Cost: O(bytes) for STL and OBJ, O(header) for PLY and OFF, O(nodes) for glTF.
    """
    if ftype == "stl":
        if _looks_ascii_stl(data):
            low = data.lower()
            # the parser reads vertices, not facets: facets missing their keywords still count
            return max(low.count(b"endfacet"), low.count(b"vertex") // 3), "ASCII STL facets"
        expected = _binary_stl_expected(data)
        # a count the bytes cannot hold is a truncated file, which the parser reports as such
        return (min(expected - 84, len(data) - 84) // 50 if expected is not None else 0), \
            "the binary STL header's count"
    if ftype == "obj":
        return _obj_triangles(data), "OBJ polygons fanned"
    if ftype in ("3mf", "zip"):
        zf = _open_zip(data)
        if _zip_kind(zf) == "3mf":
            return _3mf_triangles(zf), "3MF build items instancing their objects"
        return _gltf_triangles(_gltf_zip(zf, read=False)[1]), "glTF nodes instancing their meshes"
    if ftype in ("glb", "gltf"):
        doc = _gltf_json(data, ftype)
        return (_gltf_triangles(doc) if doc is not None else 0), "glTF nodes instancing their meshes"
    if ftype == "ply":
        end = data.find(b"end_header", 0, _HEADER_MAX)
        # one "element face N" line; a comment line that says so is not one
        for line in data[:end if end >= 0 else _HEADER_MAX].splitlines():
            parts = line.split()
            if len(parts) >= 3 and parts[:2] == [b"element", b"face"] and parts[2].isdigit():
                return int(parts[2]), "the PLY header's face count"
    if ftype == "off":
        # the keyword, then the vertex and face counts, on its line or the next; the parser
        # skips comments ('#' to the end of the line) anywhere, so this count does too
        tokens: list[bytes] = []
        for line in data[:_HEADER_MAX].splitlines():
            tokens += line.split(b"#", 1)[0].split()
            if len(tokens) >= 3:
                break
        if len(tokens) >= 3 and tokens[1].isdigit() and tokens[2].isdigit():
            return int(tokens[2]), "the OFF header's face count"
    return 0, ""


def _parse_with_trimesh(data: bytes, ftype: str) -> np.ndarray:
    import trimesh

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=ftype, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for bad input
        raise MeshError(f"could not parse the file as {ftype.upper()}: {exc}") from None
    return _trimesh_triangles(loaded, ftype.upper())


def _trimesh_triangles(loaded, what: str) -> np.ndarray:
    """(n, 3, 3) float64 triangles of what trimesh loaded, its faces checked."""
    ftype = what
    faces = getattr(loaded, "faces", None)
    vertices = getattr(loaded, "vertices", None)
    if faces is None or vertices is None or len(faces) == 0:
        raise MeshError(f"the {ftype} file has no triangles")
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"the {ftype} file does not hold triangles")
    if faces.min() < 0 or faces.max() >= len(vertices):
        bad = int(faces.max()) if faces.max() >= len(vertices) else int(faces.min())
        raise MeshError(f"the {ftype} file has a face with vertex index {bad}, "
                        f"outside the {len(vertices)} vertices")
    return vertices[faces]


def load_mesh(source, name: str | None = None, max_triangles: int | None = None) -> Mesh:
    """Load a triangle mesh from a path, bytes or a binary file object.

    Raises :class:`MeshError` for empty input, no triangles, truncated binary STL,
    NaN/inf coordinates, face indices outside the vertices and meshes whose every
    triangle has zero area; :class:`MeshTooLarge` for more than ``max_triangles``
    triangles, counted before the file is expanded where its format allows (glTF
    instancing, OBJ polygons, STL counts) and once more after.
    Cost: O(n) time and memory in the number of triangles.
    """
    data, ftype, stem = _read_source(source)
    if not data or not data.strip():
        raise MeshError("the mesh file is empty")
    ftype = ftype or _sniff_type(data)
    if max_triangles is not None:
        declared, how = _declared_triangles(data, ftype)
        if declared > max_triangles:
            raise MeshTooLarge(declared, max_triangles, how)
    if ftype in ("3mf", "zip"):
        if max_triangles is None:  # the archive's size and the model's triangles, before trimesh builds it
            declared, _ = _declared_triangles(data, ftype)
        if declared == 0:
            raise MeshError(f"the {'3MF' if _zip_kind(_open_zip(data)) == '3mf' else 'zipped glTF'} "
                            "file has no triangles")
        triangles = _parse_zip(data)
    elif ftype == "stl":
        triangles = (_parse_with_trimesh(data, "stl") if _looks_ascii_stl(data)
                     else _parse_binary_stl(data))
    else:
        triangles = _parse_with_trimesh(data, ftype)
    if triangles.shape[0] == 0:
        raise MeshError("the mesh has no triangles")
    if max_triangles is not None and triangles.shape[0] > max_triangles:
        raise MeshTooLarge(int(triangles.shape[0]), max_triangles, "")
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
