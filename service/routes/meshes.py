"""/meshes: upload, list, look up and delete meshes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response
from python_multipart.multipart import MultipartParser, parse_options_header
from python_multipart.exceptions import MultipartParseError
from starlette.concurrency import run_in_threadpool

import engine

from ..pipeline import Pipeline
from ..deps import get_pipeline, get_store, mesh_record, require_token
from ..responses import MeshInfo
from ..schemas import MIN_RESOLUTION, Structure, is_power_of_two
from ..store import BuiltinMesh, MeshRecord, Store, UploadTooLarge, UploadWriter, clean_name, extension_of
from .errors import errors, header_docs

router = APIRouter(tags=["meshes"], dependencies=[Depends(require_token)])

#: Raw-body content types and the file format each implies (None: from ?name=, else STL).
RAW_TYPES: dict[str, str | None] = {
    "model/stl": "stl",
    "model/x.stl-binary": "stl",
    "model/x.stl-ascii": "stl",
    "application/sla": "stl",
    "application/vnd.ms-pki.stl": "stl",
    "application/octet-stream": None,
    "model/obj": "obj",
    "model/gltf-binary": "glb",
    "application/ply": "ply",
    "model/ply": "ply",
    "model/3mf": "3mf",
    "application/vnd.ms-package.3dmanufacturing-3dmodel+xml": "3mf",
    "application/zip": "zip",  # a .gltf with its .bin files (or a 3MF: the engine tells from the entries)
}
#: Room for multipart boundaries and part headers above the file's own limit.
MULTIPART_SLACK = 64 * 1024
_FIELD_MAX = 1024


class _Multipart:
    """Streams a multipart body: the ``file`` part goes straight into an UploadWriter."""

    def __init__(self, store: Store, boundary: bytes):
        self.store = store
        self.writer: UploadWriter | None = None
        self.fields: dict[str, str] = {}
        self.filename: str | None = None
        self._headers: dict[bytes, bytes] = {}
        self._hf = bytearray()
        self._hv = bytearray()
        self._kind = "skip"
        self._field_name = ""
        self._field = bytearray()
        self.parser = MultipartParser(
            boundary,
            {
                "on_part_begin": self._part_begin,
                "on_header_field": lambda d, s, e: self._hf.extend(d[s:e]),
                "on_header_value": lambda d, s, e: self._hv.extend(d[s:e]),
                "on_header_end": self._header_end,
                "on_headers_finished": self._headers_finished,
                "on_part_data": self._part_data,
                "on_part_end": self._part_end,
            },
        )

    def _part_begin(self) -> None:
        self._headers = {}
        self._kind = "skip"

    def _header_end(self) -> None:
        self._headers[bytes(self._hf).lower()] = bytes(self._hv)
        self._hf.clear()
        self._hv.clear()

    def _headers_finished(self) -> None:
        _, opts = parse_options_header(self._headers.get(b"content-disposition", b""))
        name = opts.get(b"name", b"").decode("utf-8", "replace")
        if name == "file":
            if self.writer is not None:
                raise HTTPException(400, "file: more than one 'file' part in the form")
            raw = opts.get(b"filename")
            self.filename = raw.decode("utf-8", "replace") if raw is not None else None
            self.writer = self.store.open_upload(extension_of(self.filename))
            self._kind = "file"
        elif name:
            self._kind = "field"
            self._field_name = name
            self._field = bytearray()

    def _part_data(self, data: bytes, start: int, end: int) -> None:
        if self._kind == "file":
            assert self.writer is not None
            self.writer.write(data[start:end])
        elif self._kind == "field":
            self._field.extend(data[start:end])
            if len(self._field) > _FIELD_MAX:
                raise HTTPException(400, f"{self._field_name}: form field longer than {_FIELD_MAX} bytes")

    def _part_end(self) -> None:
        if self._kind == "field":
            self.fields[self._field_name] = self._field.decode("utf-8", "replace")
        self._kind = "skip"


def _content_length(request: Request) -> int | None:
    value = request.headers.get("content-length")
    if value is None:
        return None
    try:
        n = int(value)
    except ValueError:
        raise HTTPException(400, "Content-Length: not an integer") from None
    if n < 0:
        raise HTTPException(400, "Content-Length: negative")
    return n


def _too_large(limit: int) -> HTTPException:
    return HTTPException(413, f"file: upload exceeds the limit of {limit} bytes (VOXCAST_MAX_UPLOAD_BYTES)")


def _no_storage(e: OSError) -> HTTPException:
    # a full (or read-only) data volume: the upload's temp file is removed, nothing is stored
    return HTTPException(507, f"storage: the upload could not be stored ({e.strerror or e}); nothing was kept")


def _parse_and_commit(store: Store, pipeline: Pipeline, writer: UploadWriter,
                      display: str | None) -> tuple[MeshRecord, bool]:
    writer.close()
    mesh = pipeline.parse(writer.path, writer.sha256[:16])
    return store.commit(writer, display, mesh)


_UPLOAD_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["file"],
                "properties": {
                    "file": {"type": "string", "format": "binary", "description": "the mesh file (STL, OBJ, PLY, OFF, GLB, 3MF, or a ZIP of a .gltf and its .bin)"},
                    "name": {"type": "string", "description": "display name (default: the file name)"},
                },
            }
        },
        **{t: {"schema": {"type": "string", "format": "binary"}} for t in RAW_TYPES},
    },
}


#: what an upload's answer says in its headers (both 201 and 200)
_UPLOAD_HEADERS = {
    "Location": "the mesh's URL, /meshes/{id}",
    "X-Prepare": "only with `prepare`: `started` (its structure is being built in the background), `cached` "
                 "(built already) or `busy` (another such build runs and one waits: the frame will build it)",
}


@router.post(
    "/meshes",
    response_model=MeshInfo,
    status_code=201,
    summary="Upload a mesh",
    description=(
        "Upload a mesh as multipart form field `file` (optional field `name`), or as the raw body with "
        "`Content-Type: model/stl`, `application/sla` or `application/octet-stream` (optional `?name=`). "
        "Answers 201 with the new mesh, or 200 when the same bytes are already stored. "
        "Any format the engine reads is accepted: binary or ASCII STL, OBJ, PLY, OFF, GLB, 3MF, and a "
        "multi-part glTF (`.gltf` + `.bin`) as a ZIP."
    ),
    responses={201: {"description": "the new mesh", "headers": header_docs(_UPLOAD_HEADERS)},
               200: {"model": MeshInfo, "description": "these bytes were already stored",
                     "headers": header_docs(_UPLOAD_HEADERS)},
               **errors(400, 401, 413, 415, 422, 507)},
    openapi_extra={"requestBody": _UPLOAD_BODY},
)
async def upload_mesh(
    request: Request,
    response: Response,
    store: Annotated[Store, Depends(get_store)],
    pipeline: Annotated[Pipeline, Depends(get_pipeline)],
    name: Annotated[str | None, Query(max_length=200, description="display name for a raw-body upload")] = None,
    prepare: Annotated[int | None, Query(
        ge=MIN_RESOLUTION, le=engine.MAX_RESOLUTION,
        description="a grid resolution (a power of two) to build the mesh's `prepare_structure` at right after "
                    "the answer, in the background: a frame at it asked meanwhile joins that build instead of "
                    "starting its own (the viewer's first frame of an upload). The answer's `X-Prepare` says "
                    "`started`, `cached` (built already) or `busy` (another such build runs and one waits: the "
                    "frame will build it)")] = None,
    prepare_structure: Annotated[Structure, Query(description="the structure `prepare` builds")] = "k3tree",
) -> MeshInfo:
    if prepare is not None:
        top = request.app.state.settings.max_resolution
        if not is_power_of_two(prepare) or prepare > top:
            raise HTTPException(422, f"prepare: {prepare} is not a power of two from {MIN_RESOLUTION} to {top} "
                                     f"(VOXCAST_MAX_RESOLUTION)")
    ctype_raw = request.headers.get("content-type")
    ctype_b, opts = parse_options_header(ctype_raw)
    ctype = ctype_b.decode("latin-1").lower()
    limit = store.max_upload_bytes
    length = _content_length(request)
    writer: UploadWriter | None = None
    try:
        if ctype == "multipart/form-data":
            boundary = opts.get(b"boundary")
            if not boundary:
                raise HTTPException(400, "Content-Type: multipart/form-data without a boundary")
            if length is not None and length > limit + MULTIPART_SLACK:
                raise _too_large(limit)
            form = _Multipart(store, boundary)
            try:
                async for chunk in request.stream():
                    form.parser.write(chunk)
                form.parser.finalize()
            except MultipartParseError as e:
                raise HTTPException(400, f"body: malformed multipart/form-data ({e})") from None
            finally:
                writer = form.writer
            if writer is None:
                raise HTTPException(422, "file: field required (a multipart form field named 'file' with the mesh)")
            display = clean_name(form.fields.get("name")) or clean_name(name) or clean_name(form.filename)
        elif ctype in RAW_TYPES:
            if length is not None and length > limit:
                raise _too_large(limit)
            writer = store.open_upload(RAW_TYPES[ctype] or extension_of(name))
            async for chunk in request.stream():
                writer.write(chunk)
            display = clean_name(name)
        else:
            shown = ctype_raw if ctype_raw else "(none)"
            raise HTTPException(
                415,
                f"Content-Type: {shown} is not supported; send multipart/form-data with a 'file' field, "
                f"or the raw file as model/stl, application/sla or application/octet-stream",
            )
        try:
            record, created = await run_in_threadpool(_parse_and_commit, store, pipeline, writer, display)
        except engine.MeshTooLarge as e:
            raise HTTPException(413, f"file: {e} (VOXCAST_MAX_TRIANGLES)") from None
        except ValueError as e:  # engine.MeshError, or any other complaint of the engine about the bytes
            raise HTTPException(422, f"file: not a usable mesh: {e}") from None
        writer = None
    except UploadTooLarge:
        raise _too_large(limit) from None
    except OSError as e:
        raise _no_storage(e) from None
    finally:
        if writer is not None:
            writer.discard()
    if prepare is not None:  # its first frame's structure, built as the answer goes out (service.first_frame)
        response.headers["X-Prepare"] = request.app.state.first_frames.start(record, prepare, prepare_structure)
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"/meshes/{record.id}"
    return MeshInfo(**record.info())


@router.get("/meshes", response_model=list[MeshInfo], summary="List meshes (built-in samples first)",
            responses=errors(401, 413))
def list_meshes(store: Annotated[Store, Depends(get_store)]) -> list[MeshInfo]:
    return [MeshInfo(**r.info()) for r in store.list()]


@router.get("/meshes/{mesh_id}", response_model=MeshInfo, summary="One mesh", responses=errors(401, 404, 413))
def get_mesh(record: Annotated[MeshRecord, Depends(mesh_record)]) -> MeshInfo:
    return MeshInfo(**record.info())


@router.delete("/meshes/{mesh_id}", status_code=204, summary="Delete an uploaded mesh",
               responses=errors(401, 403, 404, 413))
def delete_mesh(
    record: Annotated[MeshRecord, Depends(mesh_record)],
    store: Annotated[Store, Depends(get_store)],
    pipeline: Annotated[Pipeline, Depends(get_pipeline)],
) -> Response:
    try:
        deleted = store.delete(record.id)
    except BuiltinMesh:
        raise HTTPException(403, f"mesh_id: {record.id!r} is a built-in sample and cannot be deleted") from None
    if deleted is None:
        raise HTTPException(404, f"mesh_id: no mesh with id {record.id!r}")
    pipeline.forget(deleted, remove_files=not store.is_content_builtin(deleted.sha256))
    return Response(status_code=204)
