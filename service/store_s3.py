"""The S3 backend: uploads, their metadata and voxel grids in an S3-compatible bucket
(AWS S3, MinIO, ...) that every replica shares; ``VOXCAST_STORE=s3://bucket/prefix``.

boto3 finds the endpoint and credentials itself, in the standard variables
(``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
``AWS_DEFAULT_REGION``). Layout under the prefix::

    blobs/<sha256>                              an upload's bytes, exactly as received
    meshes/<id>.json                            its metadata; this object is the commit marker
    grids/engine-<version>/<key>/r<res>.v2.npz  a voxel grid, ``voxcast-grid-v2`` (engine.gridfile;
                                                x-amz-meta-voxelize-ms: its cost, x-amz-meta-format:
                                                the layout); ``r<res>.npz``, the raw arrays an
                                                earlier release wrote, is still read

Everything is content-addressed: ids and grid keys are the first 16 hex digits of the
bytes' sha256, so whatever two replicas write under one key is the same thing. An S3 PUT
is atomic (a reader sees the whole object or none), so no reader sees a partial upload or
grid. An upload streams into the local data directory's ``tmp/`` (hashed, size-checked),
is parsed, then its blob goes up and last its metadata, with ``If-None-Match: *``: the
first writer of a mesh gets 201, every later one 412 from the store and answers 200. A
replica killed before the metadata's PUT leaves at most a blob no metadata names:
invisible, and overwritten with the same bytes by the next upload of them.

Deletes: the metadata goes first (from then the mesh is unknown to every replica that
asks the store), then the blob and the grids. A replica keeps a mesh's metadata in memory
at most ``REVALIDATE_S`` before asking the store again, and looks up through it on every
request, so a mesh deleted through one replica answers 404 on all within that time. Its
memory-cached grids and structures are keyed by content, not by id, so they cannot serve
a deleted mesh (nothing reaches them but through its metadata) and are right again if
the same bytes come back; the LRU evicts them like any other entry.
A replica that was voxelizing a mesh while another deleted it may still write its grid
afterwards: an orphan object, right for those bytes should they be uploaded again.

Every call to the store that fails for want of it (unreachable, timing out, a 5xx, a
missing bucket) raises :class:`~service.store.StoreUnavailable` (503). boto3 reconnects
on each call, so the first request after the store returns succeeds. Built-in samples are
local files, but their grids are in the store too: during an outage only what a replica
holds in memory is served.
"""

from __future__ import annotations

import io
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, TypeVar

import boto3
from botocore.config import Config
from botocore.exceptions import BotoCoreError, ClientError

import engine
from engine.gridfile import FORMAT as GRID_FORMAT

from .grid_store import grid_names, stored_resolutions
from .store import (
    _UNKNOWN_EXT,
    BuiltinMesh,
    GridStore,
    MeshRecord,
    MeshStore,
    StoreUnavailable,
    UploadWriter,
    upload_meta,
)

log = logging.getLogger("voxcast.store_s3")

#: How long a replica trusts the metadata it read before asking the store again: a delete
#: through another replica is honoured within this (plus one request), well under 1 s,
#: while a mesh rendered many times a second costs the store at most 4 GETs a second.
REVALIDATE_S = 0.25

#: A store that does not answer must give a quick 503, not hold the request for boto3's
#: default minute of retries.
_CONFIG = dict(connect_timeout=2, read_timeout=20, retries={"max_attempts": 2, "mode": "standard"})

_MISSING = {"NoSuchKey", "404", "NotFound"}
_T = TypeVar("_T")


def parse_url(url: str) -> tuple[str, str]:
    """``s3://bucket/some/prefix`` -> ``("bucket", "some/prefix/")`` (the prefix may be empty)."""
    bucket, _, prefix = url.removeprefix("s3://").partition("/")
    prefix = prefix.strip("/")
    return bucket, f"{prefix}/" if prefix else ""


def make_client() -> Any:
    # An explicit endpoint (MinIO, a test server) is addressed by path: virtual-host
    # addressing would need a DNS name per bucket.
    style = "path" if os.environ.get("AWS_ENDPOINT_URL") else "auto"
    return boto3.client("s3", config=Config(s3={"addressing_style": style}, **_CONFIG))


def _code(e: ClientError) -> str:
    return str(e.response.get("Error", {}).get("Code", ""))


class _Bucket:
    """One bucket under one prefix; every failure of the store itself becomes StoreUnavailable."""

    def __init__(self, client: Any, bucket: str, prefix: str):
        self.client = client
        self.bucket = bucket
        self.prefix = prefix
        self.url = f"s3://{bucket}/{prefix}"

    def call(self, what: str, fn: Callable[..., _T], **kw: Any) -> _T:
        try:
            return fn(Bucket=self.bucket, **kw)
        except ClientError as e:
            if _code(e) in _MISSING or _code(e) == "PreconditionFailed":
                raise  # an answer about the object, for the caller
            raise StoreUnavailable(f"{self.url} refused to {what} ({_code(e)}: "
                                   f"{e.response.get('Error', {}).get('Message', e)})") from None
        except BotoCoreError as e:
            raise StoreUnavailable(f"cannot {what} at {self.url} ({e})") from None

    def get(self, key: str) -> tuple[bytes, dict[str, str]] | None:
        """The object's bytes and user metadata, None when there is none."""
        try:
            obj = self.call(f"read {key}", self.client.get_object, Key=self.prefix + key)
            return obj["Body"].read(), obj.get("Metadata", {})
        except ClientError:
            return None
        except BotoCoreError as e:  # the body's stream broke off
            raise StoreUnavailable(f"cannot read {key} at {self.url} ({e})") from None

    def put(self, key: str, body: Any, exclusive: bool, metadata: dict[str, str] | None = None) -> bool:
        """Write a whole object; ``exclusive``: only if none exists (False when one did)."""
        kw: dict[str, Any] = {"Key": self.prefix + key, "Body": body, "Metadata": metadata or {}}
        if exclusive:
            kw["IfNoneMatch"] = "*"
        try:
            self.call(f"write {key}", self.client.put_object, **kw)
            return True
        except ClientError:  # 412: another writer was first
            return False

    def delete(self, key: str) -> None:
        self.call(f"delete {key}", self.client.delete_object, Key=self.prefix + key)

    def keys(self, under: str) -> list[str]:
        """Every key under ``prefix + under``, relative to the prefix."""
        out: list[str] = []
        token: dict[str, str] = {}
        while True:
            page = self.call(f"list {under}", self.client.list_objects_v2, Prefix=self.prefix + under, **token)
            out += [o["Key"][len(self.prefix):] for o in page.get("Contents", [])]
            if not page.get("IsTruncated"):
                return out
            token = {"ContinuationToken": page["NextContinuationToken"]}


class S3Grids(GridStore):
    """Voxel grids as ``.npz`` objects: one replica voxelizes, every other reads. Written as v2
    (``r<res>.v2.npz``), read as v2, else v1 (``r<res>.npz``): one GET more for a grid stored by
    an earlier release, or not stored at all."""

    source = "store"

    def __init__(self, bucket: _Bucket):
        self.bucket = bucket
        self.root = f"grids/engine-{engine.__version__}/"

    def _key(self, key: str, resolution: int, name: str | None = None) -> str:
        return f"{self.root}{key}/{name or grid_names(resolution)[0]}"

    def load(self, key: str, resolution: int) -> tuple[Any, float | None] | None:
        for name in grid_names(resolution):
            got = self.bucket.get(self._key(key, resolution, name))
            if got is None:
                continue
            data, meta = got
            try:
                grid = engine.VoxelGrid.load(io.BytesIO(data))
            except Exception as e:  # a damaged object: the next layout's, else voxelize again (and write a good one)
                log.warning("could not load grid %s/%s (%s); voxelizing again", key, name, e)
                self.bucket.delete(self._key(key, resolution, name))
                continue
            if int(grid.resolution) != resolution:
                continue
            ms = meta.get("voxelize-ms")
            return grid, float(ms) if ms else None
        return None

    def save(self, key: str, resolution: int, grid: Any, voxelize_ms: float) -> None:
        buf = io.BytesIO()
        grid.save(buf)
        try:
            # First writer wins: any other replica's grid of this key is the same grid.
            self.bucket.put(self._key(key, resolution), buf.getvalue(), exclusive=True,
                            metadata={"voxelize-ms": f"{voxelize_ms:.3f}", "format": GRID_FORMAT})
        except StoreUnavailable as e:  # the request has its grid; a later one saves it
            log.warning("could not persist grid %s/%s: %s", key, resolution, e)

    def resolutions(self, key: str) -> list[int]:
        try:
            return stored_resolutions(self.bucket.keys(f"{self.root}{key}/"))
        except StoreUnavailable as e:  # then the grid is voxelized, as without a store
            log.warning("could not list the grids of %s: %s", key, e)
            return []

    def remove(self, key: str) -> None:
        try:
            for k in self.bucket.keys(f"{self.root}{key}/"):
                self.bucket.delete(k)
        except StoreUnavailable as e:  # the mesh is gone already; its grids are only orphans
            log.warning("could not remove the grids of %s: %s", key, e)


class S3Store(MeshStore):
    """Uploads and grids in a bucket (the module docstring's layout), built-ins from the local
    models folder; the local data directory holds only uploads in progress."""

    def __init__(self, url: str, data_dir: Path, models_dir: Path, max_upload_bytes: int,
                 client: Any | None = None):
        super().__init__(data_dir, models_dir, max_upload_bytes)
        bucket, prefix = parse_url(url)
        self.bucket = _Bucket(client or make_client(), bucket, prefix)
        self.grids = S3Grids(self.bucket)
        self._seen: dict[str, tuple[float, MeshRecord]] = {}
        self._seen_lock = threading.Lock()

    def _record(self, meta: dict[str, Any]) -> MeshRecord:
        return MeshRecord(
            id=meta["id"], name=meta["name"], triangles=meta["triangles"],
            degenerate_triangles=meta["degenerate_triangles"], bounds=meta["bounds"], bytes=meta["bytes"],
            sha256=meta["sha256"], builtin=False, format=meta.get("format"), created=meta.get("created"),
        )

    def _fetch(self, mid: str) -> MeshRecord | None:
        got = self.bucket.get(f"meshes/{mid}.json")
        if got is None:
            with self._seen_lock:
                self._seen.pop(mid, None)
            return None
        try:
            record = self._record(json.loads(got[0]))
        except (ValueError, KeyError, TypeError) as e:
            log.warning("unreadable metadata for %s: %s", mid, e)
            return None
        with self._seen_lock:
            self._seen[mid] = (time.monotonic(), record)
        return record

    def _read_upload(self, mid: str) -> MeshRecord | None:
        with self._seen_lock:
            seen = self._seen.get(mid)
        if seen is not None and time.monotonic() - seen[0] < REVALIDATE_S:
            return seen[1]
        return self._fetch(mid)

    def _upload_ids(self) -> list[str]:
        return [k.removeprefix("meshes/").removesuffix(".json")
                for k in self.bucket.keys("meshes/") if k.endswith(".json")]

    def list(self) -> list[MeshRecord]:
        with self._seen_lock:  # a listing reads every mesh's metadata afresh
            self._seen.clear()
        return super().list()

    def commit(self, up: UploadWriter, name: str | None, mesh: Any) -> tuple[MeshRecord, bool]:
        try:
            up.close()
            sha = up.sha256
            mid = sha[:16]
            existing = self._fetch(mid)
            if existing is not None:
                return existing, False
            meta = upload_meta(up, name, mesh)
            # The blob is whole before the metadata names it: no reader finds a mesh without bytes.
            # Not exclusive: a concurrent writer of this key writes the very same bytes.
            with open(up.path, "rb") as f:
                self.bucket.put(f"blobs/{sha}", f, exclusive=False)
            created = self.bucket.put(f"meshes/{mid}.json", json.dumps(meta).encode(),
                                      exclusive=True)
            record = self._fetch(mid) or self._record(meta)  # deleted in between: report what we wrote
            return record, created
        finally:
            up.discard()

    def delete(self, mesh_id: str) -> MeshRecord | None:
        record = self.get(mesh_id)
        if record is None:
            return None
        if record.builtin:
            raise BuiltinMesh(mesh_id)
        # The metadata goes first: from that moment every replica that asks finds no mesh.
        self.bucket.delete(f"meshes/{record.id}.json")
        with self._seen_lock:
            self._seen.pop(record.id, None)
        self.bucket.delete(f"blobs/{record.sha256}")
        return record

    def open_mesh(self, record: MeshRecord) -> Any:
        if record.builtin:
            return record.path
        got = self.bucket.get(f"blobs/{record.sha256}")
        if got is None and self._fetch(record.id) is None:  # deleted since the request looked it up
            raise FileNotFoundError(f"mesh {record.id} was deleted")
        if got is None:
            raise StoreUnavailable(f"{self.bucket.url} has metadata but no bytes for mesh {record.id} "
                                   "(deleted while it was read?)")
        f = io.BytesIO(got[0])
        f.name = f"{record.id}.{record.format or _UNKNOWN_EXT}"  # the engine reads the format from it
        return f
