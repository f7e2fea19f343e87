"""HTTP caching of frames: a strong ETag from the mesh, the engine and the normalised request,
Cache-Control for a CDN, If-None-Match (RFC 9110) answered without rendering, and no stale 304
for a deleted mesh.

"Without rendering" is read from the server's own count of frames rendered (``/health``),
not from a time.
"""
from __future__ import annotations

import re

import pytest
import trimesh

from service.caching import MAX_AGE, none_match

pytestmark = pytest.mark.usefixtures("check_alive")

FRAME = {"width": 20, "height": 16, "resolution": 16}
URL = "/meshes/menger/frame"


def rendered(client) -> int:
    return client.get("/health").json()["frames_rendered"]


def etag_of(r) -> str:
    assert r.status_code == 200, r.text
    tag = r.headers["etag"]
    assert re.fullmatch(r'"[0-9a-f]{32}"', tag), tag  # strong: no W/
    return tag


def test_a_frame_has_a_strong_etag_and_is_cacheable_for_ever(client):
    r = client.get(URL, params=FRAME)
    etag_of(r)
    cc = [p.strip() for p in r.headers["cache-control"].split(",")]
    assert "public" in cc and "immutable" in cc and f"max-age={MAX_AGE}" in cc and MAX_AGE >= 31536000
    raw = client.get(URL, params={**FRAME, "format": "npy"})
    assert etag_of(raw) != r.headers["etag"] and raw.headers["cache-control"] == r.headers["cache-control"]


def test_get_and_post_of_the_same_scene_share_the_etag_and_other_scenes_do_not(client):
    base = etag_of(client.get(URL, params=FRAME))
    same = [
        client.get(URL, params={**FRAME, "structure": "k3tree", "fov": "60", "format": "png", "mode": "shaded"}),
        client.get(URL, params={"resolution": 16, "height": 16, "width": 20}),  # another order
        client.get(URL, params={**FRAME, "quality": 7}),  # png ignores quality
        client.post(URL, json=FRAME),
        client.post(URL, json={**FRAME, "background": [255, 255, 255], "fov": 60}),
    ]
    assert [etag_of(r) for r in same] == [base] * len(same)
    lit = {"light": "-1,-2,-1", "shadows": "true"}
    assert (etag_of(client.get(URL, params={**FRAME, **lit}))
            == etag_of(client.post(URL, json={**FRAME, "lights": [{"direction": [-1, -2, -1], "shadows": True}]})))
    other = [
        client.get(URL, params={**FRAME, "structure": "octree"}),  # the same pixels, another request
        client.get(URL, params={**FRAME, "width": 21}),
        client.get(URL, params={**FRAME, "format": "jpeg"}),
        client.get(URL, params={**FRAME, "format": "jpeg", "quality": 50}),
        client.get(URL, params={**FRAME, "background": "transparent"}),
        client.get("/meshes/teapot/frame", params=FRAME),
    ]
    tags = [etag_of(r) for r in other]
    assert base not in tags and len(set(tags)) == len(tags)


@pytest.mark.parametrize("header", [
    "{etag}", "W/{etag}", '"0000", {etag}', '"a,b", W/{etag} , "x"', "*",
])
def test_if_none_match_answers_304_without_rendering(client, header):
    etag = etag_of(client.get(URL, params=FRAME))
    before = rendered(client)
    r = client.get(URL, params=FRAME, headers={"If-None-Match": header.format(etag=etag)})
    assert r.status_code == 304, r.text
    assert r.content == b""
    assert r.headers["etag"] == etag and "immutable" in r.headers["cache-control"]
    assert "x-rays-primary" not in r.headers
    assert rendered(client) == before


@pytest.mark.parametrize("header", ['"0000"', 'W/"0000", "1111"', "{bare}", 'W/{etag}x', "{etag}, garbage"])
def test_a_non_matching_or_malformed_if_none_match_renders(client, header):
    etag = etag_of(client.get(URL, params=FRAME))
    before = rendered(client)
    r = client.get(URL, params=FRAME, headers={"If-None-Match": header.format(etag=etag, bare=etag[1:-1])})
    assert r.status_code == 200 and r.headers["etag"] == etag
    assert rendered(client) == before + 1


def test_a_post_whose_if_none_match_matches_is_412_unrendered(client):
    etag = etag_of(client.post(URL, json=FRAME))
    before = rendered(client)
    r = client.post(URL, json=FRAME, headers={"If-None-Match": etag})
    assert r.status_code == 412 and "If-None-Match" in r.json()["detail"]
    assert r.headers["cache-control"] == "no-store"
    assert rendered(client) == before


def test_a_bad_request_is_422_before_any_304(client):
    r = client.get(URL, params={**FRAME, "width": 0}, headers={"If-None-Match": "*"})
    assert r.status_code == 422 and r.headers["cache-control"] == "no-store"


def test_a_deleted_mesh_s_frame_is_404_not_a_stale_304(client):
    box = trimesh.creation.box(extents=(1.0, 1.5, 2.0))
    body = box.export(file_type="stl")
    body = b"test_service_caching delete".ljust(80, b" ") + body[80:]
    r = client.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
    assert r.status_code in (200, 201), r.text
    mid = r.json()["id"]
    url = f"/meshes/{mid}/frame"
    etag = etag_of(client.get(url, params=FRAME))
    assert client.get(url, params=FRAME, headers={"If-None-Match": etag}).status_code == 304
    assert client.delete(f"/meshes/{mid}").status_code in (200, 204)
    before = rendered(client)
    for header in (etag, "*"):
        r = client.get(url, params=FRAME, headers={"If-None-Match": header})
        assert r.status_code == 404, r.text
        assert r.headers["cache-control"] == "no-store" and "etag" not in r.headers
    assert rendered(client) == before


def test_none_match_follows_rfc_9110_weak_comparison():
    tag = '"abc"'
    assert none_match('"abc"', tag) and none_match('W/"abc"', tag) and none_match(' * ', tag)
    assert none_match('"x", W/"abc"', tag) and none_match('"a,b","abc"', tag)
    assert not none_match(None, tag) and not none_match('"abcd"', tag) and not none_match("abc", tag)
    assert not none_match('"x", abc', tag) and not none_match('"a,b"', tag) and not none_match("", tag)


def test_an_etag_follows_the_png_deflater(monkeypatch):
    """The same request's PNG written by another deflater (ISA-L or zlib, another version, a CPU
    of another family) is other bytes: it must carry another tag, and the same one otherwise."""
    import service.caching
    from service.schemas import FrameRequest

    request = FrameRequest(**FRAME)
    before = service.caching.frame_etag("ab" * 32, request)
    assert service.caching.frame_etag("ab" * 32, request) == before
    monkeypatch.setattr(service.caching, "png_encoder", lambda: "zlib 0.0")
    assert service.caching.frame_etag("ab" * 32, request) != before
