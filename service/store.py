"""The mesh store: :class:`Store`, what the service needs of one, and :class:`MeshStore`,
content-addressed on a local disk, plus the built-in samples.

The routes and the pipeline use a store only through :class:`Store`'s methods and its
``grids`` (a :class:`~service.grid_store.GridStore`); the other backend, :class:`service.store_s3.S3Store`
(``VOXCAST_STORE=s3://bucket/prefix``), is a subclass in a module of its own, chosen in
``service.app.create_app``. A backend that cannot reach its storage raises
:class:`StoreUnavailable`, which the app answers with 503.

Layout of :class:`MeshStore` under the data directory::

    meshes/<id>.<ext>     the uploaded bytes, exactly as received
    meshes/<id>.json      its metadata (MeshInfo fields); this file is the commit marker
    tmp/                  uploads in progress (``upload-<random>.<ext>``, locked by their writer)
    grids/...             voxel grids (:class:`service.grid_files.GridFiles`, this store's ``grids``)

An upload is streamed into ``tmp/`` while it is hashed and its size is
checked, parsed by the engine, then moved into ``meshes/`` with
``os.replace`` and committed by hard-linking its metadata JSON into place
(``os.link`` fails if another process committed the same bytes first, so
201/200 is decided atomically even across uvicorn workers). A process killed
at any point leaves either nothing in ``meshes/`` or a complete file; temp files
whose writer is gone (no process holds their lock: :mod:`service.tmpfiles`) are
removed when a store is next opened, by any process on the volume.

Uploaded ids are the first 16 hex digits of the sha256 of the bytes. Built-in
samples are the mesh files in the models folder; their id is the file stem.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import logging
import os
import re
import secrets
import threading
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import engine

from .grid_files import GridFiles
from .grid_store import GridStore, StorageFull  # noqa: F401  (re-exported: their old home)
from .tmpfiles import create_owned, remove_if_abandoned

log = logging.getLogger("voxcast.store")

#: File extensions the store keeps (and that built-ins may have): what the engine reads.
MESH_EXTENSIONS = ("stl", "obj", "ply", "off", "glb", "3mf", "zip")  # zip: a .gltf with its .bin files
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")
_NAME_MAX = 200
#: Suffix of a stored file whose format nobody named: not one the engine knows, so it sniffs.
_UNKNOWN_EXT = "mesh"


class UploadTooLarge(Exception):
    """The upload passed ``max_upload_bytes`` while streaming."""

    def __init__(self, limit: int):
        super().__init__(f"upload exceeds the limit of {limit} bytes")
        self.limit = limit


class BuiltinMesh(Exception):
    """A built-in sample cannot be deleted."""


class StoreUnavailable(Exception):
    """The storage behind a store did not answer (or refused): the request cannot be served now."""


@dataclass(frozen=True)
class MeshRecord:
    id: str
    name: str
    triangles: int
    degenerate_triangles: int
    bounds: list[list[float]]
    bytes: int
    sha256: str
    builtin: bool
    format: str | None
    created: str | None = None
    path: Path = field(default=Path(), compare=False)

    @property
    def content_key(self) -> str:
        """Key of the geometry (not of the id): identical bytes share grids and structures."""
        return self.sha256[:16]

    def info(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("path")
        return d


def clean_name(name: str | None) -> str | None:
    if name is None:
        return None
    name = "".join(ch for ch in name if ch.isprintable()).strip()
    return name[:_NAME_MAX] or None


def extension_of(filename: str | None) -> str | None:
    if not filename:
        return None
    ext = Path(filename).suffix.lower().lstrip(".")
    return ext if ext in MESH_EXTENSIONS else None


def _write_json_tmp(directory: Path, data: dict[str, Any]) -> Path:
    tmp = directory / f".meta-{secrets.token_hex(8)}.json"
    try:
        with create_owned(tmp, "x") as f:
            json.dump(data, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
    except OSError:  # a full disk: no half-written file stays behind
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return tmp


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class UploadWriter:
    """A temp file in the data dir that hashes and size-checks what is written to it."""

    def __init__(self, path: Path, ext: str | None, limit: int):
        self.path = path
        self.ext = ext
        self.limit = limit
        self.size = 0
        self._hash = hashlib.sha256()
        self._file = create_owned(path)  # locked until discard(): see service.tmpfiles

    def write(self, data: bytes) -> None:
        if not data:
            return
        self.size += len(data)
        if self.size > self.limit:
            raise UploadTooLarge(self.limit)
        self._hash.update(data)
        self._file.write(data)

    @property
    def sha256(self) -> str:
        return self._hash.hexdigest()

    def close(self) -> None:
        """Every byte on disk; the file stays open, so its lock says it is still in use."""
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())

    def discard(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        with contextlib.suppress(OSError):  # last: the lock goes with it
            self._file.close()


def upload_meta(up: "UploadWriter", name: str | None, mesh: Any) -> dict[str, Any]:
    """The metadata (MeshInfo fields) of a finished upload whose bytes parse as ``mesh``: what
    every backend stores as the upload's commit marker."""
    sha = up.sha256
    return {
        "id": sha[:16],
        "name": clean_name(name) or sha[:16],
        "triangles": int(len(mesh)),
        "degenerate_triangles": int(mesh.degenerate_triangles),
        "bounds": [[float(v) for v in row] for row in mesh.bounds],
        "bytes": up.size,
        "sha256": sha,
        "builtin": False,
        "format": up.ext,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


class Store(ABC):
    """What the service needs of a mesh store (see the module docstring)."""

    max_upload_bytes: int  # the largest upload open_upload's writer accepts
    grids: GridStore  # the voxel grids of this store's meshes

    @abstractmethod
    def open_upload(self, ext: str | None) -> UploadWriter:
        """A writer for an upload's bytes; ``ext`` None lets the engine tell the format from them."""

    @abstractmethod
    def commit(self, up: UploadWriter, name: str | None, mesh: Any) -> tuple[MeshRecord, bool]:
        """Store a finished upload whose bytes parse as ``mesh`` (an ``engine.Mesh``: the caller
        parsed it once, with its limits): ``(record, created)``."""

    @abstractmethod
    def get(self, mesh_id: str) -> MeshRecord | None:
        """A mesh (upload or built-in) by id, None when unknown."""

    @abstractmethod
    def list(self) -> list[MeshRecord]:
        """Every mesh, built-in samples first."""

    @abstractmethod
    def delete(self, mesh_id: str) -> MeshRecord | None:
        """Remove an upload; None when unknown, ``BuiltinMesh`` for a sample."""

    @abstractmethod
    def is_content_builtin(self, sha256: str) -> bool:
        """Whether a built-in sample has these bytes (its grids are shared with the upload)."""

    @abstractmethod
    def open_mesh(self, record: MeshRecord) -> Any:
        """The mesh's bytes as ``engine.load_mesh`` takes them (a path or a named binary file object)."""


class MeshStore(Store):
    """Uploads in a local data directory, built-ins in a models folder (the module docstring's layout)."""

    def __init__(self, data_dir: Path, models_dir: Path, max_upload_bytes: int):
        self.data_dir = Path(data_dir)
        self.models_dir = Path(models_dir)
        self.max_upload_bytes = max_upload_bytes
        self.meshes_dir = self.data_dir / "meshes"
        self.tmp_dir = self.data_dir / "tmp"
        self._ready = False
        self._lock = threading.Lock()
        self._builtins: dict[Path, tuple[tuple[int, int], MeshRecord | None]] = {}
        self.grids: GridStore = GridFiles(self.data_dir)

    # -- setup ---------------------------------------------------------------
    def ensure(self) -> None:
        """Create the folders and drop temp files nobody owns any more (once)."""
        if self._ready:
            return
        with self._lock:
            if self._ready:
                return
            self.meshes_dir.mkdir(parents=True, exist_ok=True)
            self.tmp_dir.mkdir(parents=True, exist_ok=True)
            for p in list(self.tmp_dir.iterdir()) + list(self.meshes_dir.glob(".meta-*")):
                remove_if_abandoned(p)
            self._ready = True

    # -- uploads -------------------------------------------------------------
    def open_upload(self, ext: str | None) -> UploadWriter:
        self.ensure()
        ext = ext if ext in MESH_EXTENSIONS else None
        path = self.tmp_dir / f"upload-{secrets.token_hex(8)}.{ext or _UNKNOWN_EXT}"
        return UploadWriter(path, ext, self.max_upload_bytes)

    def commit(self, up: UploadWriter, name: str | None, mesh: Any) -> tuple[MeshRecord, bool]:
        """Move the finished upload, whose bytes parse as ``mesh``, into the store.

        Returns ``(record, created)``. The temp file is gone afterwards in every case; when
        the disk fails (full) the OSError comes out and nothing of the upload is left.
        """
        try:
            up.close()
            sha = up.sha256
            mid = sha[:16]
            existing = self._read_upload(mid)
            if existing is not None:
                return existing, False
            final = self.meshes_dir / f"{mid}.{up.ext or _UNKNOWN_EXT}"
            meta = dict(upload_meta(up, name, mesh), file=final.name)
            os.replace(up.path, final)
            try:
                tmp_meta = _write_json_tmp(self.meshes_dir, meta)
            except OSError:
                # not committed: the moved bytes go too, unless a commit of the same bytes owns them now
                if not (self.meshes_dir / f"{mid}.json").exists():
                    with contextlib.suppress(OSError):
                        final.unlink()
                raise
            try:
                os.link(tmp_meta, self.meshes_dir / f"{mid}.json")
                created = True
            except FileExistsError:
                created = False  # another request (or worker) committed the same bytes
            except OSError:  # a filesystem without hard links
                os.replace(tmp_meta, self.meshes_dir / f"{mid}.json")
                created = True
            finally:
                with contextlib.suppress(FileNotFoundError):
                    tmp_meta.unlink()
            _fsync_dir(self.meshes_dir)
            record = self._read_upload(mid)
            if record is None:  # deleted in between: report what we wrote
                record = self._record_from_meta(meta)
            return record, created
        finally:
            up.discard()

    # -- lookup --------------------------------------------------------------
    def _record_from_meta(self, meta: dict[str, Any]) -> MeshRecord:
        return MeshRecord(
            id=meta["id"],
            name=meta["name"],
            triangles=meta["triangles"],
            degenerate_triangles=meta["degenerate_triangles"],
            bounds=meta["bounds"],
            bytes=meta["bytes"],
            sha256=meta["sha256"],
            builtin=False,
            format=meta.get("format"),
            created=meta.get("created"),
            path=self.meshes_dir / meta["file"],
        )

    def _read_upload(self, mid: str) -> MeshRecord | None:
        self.ensure()
        try:
            with open(self.meshes_dir / f"{mid}.json", encoding="utf-8") as f:
                meta = json.load(f)
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as e:
            log.warning("unreadable metadata for %s: %s", mid, e)
            return None
        record = self._record_from_meta(meta)
        return record if record.path.exists() else None

    def _builtin_files(self) -> dict[str, Path]:
        files: dict[str, Path] = {}
        if not self.models_dir.is_dir():
            return files
        for p in sorted(self.models_dir.iterdir()):
            if p.is_file() and not p.name.startswith(".") and p.suffix.lower().lstrip(".") in MESH_EXTENSIONS:
                files.setdefault(p.stem, p)
        return files

    def _builtin_record(self, path: Path) -> MeshRecord | None:
        st = path.stat()
        stamp = (st.st_size, st.st_mtime_ns)
        with self._lock:
            cached = self._builtins.get(path)
        if cached is not None and cached[0] == stamp:
            return cached[1]
        record: MeshRecord | None
        try:
            data = path.read_bytes()
            mesh = engine.load_mesh(path)
            record = MeshRecord(
                id=path.stem,
                name=path.stem,
                triangles=int(len(mesh)),
                degenerate_triangles=int(mesh.degenerate_triangles),
                bounds=[[float(v) for v in row] for row in mesh.bounds],
                bytes=len(data),
                sha256=hashlib.sha256(data).hexdigest(),
                builtin=True,
                format=path.suffix.lower().lstrip("."),
                path=path,
            )
        except (OSError, ValueError) as e:
            log.warning("built-in sample %s is not usable: %s", path, e)
            record = None
        with self._lock:
            self._builtins[path] = (stamp, record)
        return record

    def get(self, mesh_id: str) -> MeshRecord | None:
        if not _ID_RE.match(mesh_id):
            return None
        path = self._builtin_files().get(mesh_id)
        if path is not None:
            return self._builtin_record(path)
        return self._read_upload(mesh_id)

    def list(self) -> list[MeshRecord]:
        self.ensure()
        out = [r for p in self._builtin_files().values() if (r := self._builtin_record(p)) is not None]
        uploads = [r for mid in self._upload_ids() if (r := self._read_upload(mid)) is not None]
        uploads.sort(key=lambda r: (r.created or "", r.id))
        return out + uploads

    def _upload_ids(self) -> list[str]:
        return [p.stem for p in self.meshes_dir.glob("*.json") if not p.name.startswith(".")]

    def delete(self, mesh_id: str) -> MeshRecord | None:
        record = self.get(mesh_id)
        if record is None:
            return None
        if record.builtin:
            raise BuiltinMesh(mesh_id)
        # The metadata goes first: from that moment the mesh is unknown.
        with contextlib.suppress(FileNotFoundError):
            (self.meshes_dir / f"{record.id}.json").unlink()
        with contextlib.suppress(FileNotFoundError):
            record.path.unlink()
        return record

    def is_content_builtin(self, sha256: str) -> bool:
        return any(
            r is not None and r.sha256 == sha256
            for r in (self._builtin_record(p) for p in self._builtin_files().values())
        )

    def open_mesh(self, record: MeshRecord) -> Any:
        return record.path
