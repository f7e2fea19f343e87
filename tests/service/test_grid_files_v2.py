"""The grid stores' two layouts: v2 (``r<res>.v2.npz``, engine/gridfile.py) written and read,
v1 (``r<res>.npz``, what an earlier release wrote) still read, on disk (``GridFiles``) and in
S3 (``S3Grids``, against moto's in-process mock: no server); a damaged object of either is
removed and the next layout (or a voxelization) serves; a full volume is judged on v2's bytes."""
from __future__ import annotations

import io
import subprocess

import boto3
import numpy as np
import pytest
from moto import mock_aws

import engine
from engine.gridfile import FORMAT
from service.grid_files import GridFiles
from service.grid_store import grid_names, stored_resolutions
from service.store_s3 import S3Grids, _Bucket
from service_support import MODELS

KEY = "0123456789abcdef"


@pytest.fixture(scope="module")
def grids():
    """The teapot at 16 (with its pairs, as the service keeps it), another grid at 16, one at 8."""
    teapot = engine.voxelize(engine.load_mesh(MODELS / "teapot.stl"), 16, keep_pairs=True)
    other, eight = engine.VoxelGrid.from_coords([[1, 2, 3], [15, 15, 15]], 16), engine.VoxelGrid.from_coords([[7, 0, 7]], 8)
    return teapot, other, eight


def _same(a, b) -> None:
    assert a.coords.tobytes() == b.coords.tobytes() and a.normals.tobytes() == b.normals.tobytes()
    assert (a.pairs is None) == (b.pairs is None) and a.nbytes == b.nbytes
    if a.pairs is not None:
        assert all(getattr(a.pairs, k).tobytes() == getattr(b.pairs, k).tobytes()
                   for k in ("starts", "tri_ids", "tri_unit", "tri_area"))


def test_stored_resolutions_reads_both_layouts_names():
    names = ["x/r16.npz", "x/r32.v2.npz", "r16.v2.npz", "r64.v3.npz", "r.npz", "rx.npz", "r8.json",
             ".tmp-1.npz", "r128.v2.npz.part", "v2.npz"]
    assert stored_resolutions(names) == [16, 32]
    assert grid_names(8) == ["r8.v2.npz", "r8.npz"]


def test_grid_files_write_v2_and_read_v1_and_prefer_v2(tmp_path, grids):
    teapot, other, eight = grids
    files = GridFiles(tmp_path)
    files.save(KEY, 16, teapot, 12.5)
    folder = files.root / KEY
    assert sorted(p.name for p in folder.iterdir()) == ["r16.json", "r16.v2.npz"]
    with np.load(folder / "r16.v2.npz") as z:
        assert str(z["format"]) == FORMAT
    grid, ms = files.load(KEY, 16)
    _same(teapot, grid)
    assert ms == 12.5
    # an earlier release's v1 file of another resolution: read, listed; a v1 file beside a v2 one: not read
    eight.save(folder / "r8.npz", version=1)
    other.save(folder / "r16.npz", version=1)
    assert files.resolutions(KEY) == [8, 16]
    _same(eight, files.load(KEY, 8)[0])
    _same(teapot, files.load(KEY, 16)[0])
    # a damaged v2 file is removed and the v1 one serves; a damaged v1 one is removed in turn
    (folder / "r16.v2.npz").write_bytes(b"PK\x03\x04 not a zip")
    _same(other, files.load(KEY, 16)[0])
    assert not (folder / "r16.v2.npz").exists()
    (folder / "r16.npz").write_bytes((folder / "r16.npz").read_bytes()[:-40])
    assert files.load(KEY, 16) is None and not (folder / "r16.npz").exists()
    files.remove(KEY)
    assert not folder.exists()


@pytest.fixture
def bucket():
    with mock_aws():
        client = boto3.client("s3", region_name="us-east-1", aws_access_key_id="t", aws_secret_access_key="t")
        client.create_bucket(Bucket="grids")
        yield _Bucket(client, "grids", "p/")


def test_s3_grids_write_v2_with_its_format_and_read_v1(bucket, grids):
    teapot, other, eight = grids
    store = S3Grids(bucket)
    store.save(KEY, 16, teapot, 7.25)
    v2 = f"{store.root}{KEY}/r16.v2.npz"
    assert bucket.keys(store.root) == [v2]
    head = bucket.client.head_object(Bucket="grids", Key="p/" + v2)
    assert head["Metadata"] == {"voxelize-ms": "7.250", "format": FORMAT}
    grid, ms = store.load(KEY, 16)
    _same(teapot, grid)
    assert ms == 7.25
    # objects an earlier release wrote (v1's name, no format in its metadata)
    for res, g in ((8, eight), (16, other)):
        buf = io.BytesIO()
        g.save(buf, version=1)
        bucket.put(f"{store.root}{KEY}/r{res}.npz", buf.getvalue(), exclusive=True, metadata={"voxelize-ms": "3.000"})
    assert store.resolutions(KEY) == [8, 16]
    got, ms = store.load(KEY, 8)
    _same(eight, got)
    assert ms == 3.0
    _same(teapot, store.load(KEY, 16)[0])  # v2 before v1
    # a damaged v2 object: deleted, and the v1 one serves; then that one damaged: deleted, None
    bucket.put(v2, b"not a grid", exclusive=False)
    _same(other, store.load(KEY, 16)[0])
    assert bucket.get(v2) is None
    bucket.put(f"{store.root}{KEY}/r16.npz", b"PK", exclusive=False)
    assert store.load(KEY, 16) is None and store.resolutions(KEY) == [8]
    store.remove(KEY)
    assert bucket.keys(store.root) == []


def test_a_grid_too_big_as_v1_is_saved_as_v2_on_a_small_volume(tmp_path):
    """The disk limit is met by v2's bytes: the bunny at 128^3 is 2.9 MB as v1, 0.68 MB as v2;
    on a 1 MiB volume it is saved (and nothing else is left there), where v1 would be a 507."""
    from test_service_limits import _app, _send, _small_tmpfs

    data = tmp_path / "data"
    _small_tmpfs(data, "1m")
    try:
        frame = ("GET", "/meshes/bunny/frame", {"params": {"resolution": 128, "width": 32, "height": 24}})
        (r,) = _send(_app(tmp_path), frame)
        assert r.status_code == 200 and r.headers["x-grid-source"] == "voxelized", r.text
        (saved,) = data.rglob("r128.v2.npz")
        grid = engine.VoxelGrid.load(saved)
        v1 = tmp_path / "v1.npz"
        grid.save(v1, version=1)
        assert v1.stat().st_size > 2**20 > saved.stat().st_size
        assert sorted(p.name for p in data.rglob("*") if p.is_file()) == ["r128.json", "r128.v2.npz"]
        (again,) = _send(_app(tmp_path), frame)
        assert again.headers["x-grid-source"] == "disk" and again.content == r.content
    finally:
        subprocess.run(["umount", "-l", str(data)], capture_output=True, timeout=10)
