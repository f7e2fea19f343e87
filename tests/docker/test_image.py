"""docker/Dockerfile, built and run: what a user's ``docker run`` of the image gets.

One container of the image as it is configured (its own CMD, workers and volume; only PORT
is the test's) serves the whole module; every request is bounded. The image's warm-up must
have compiled every kernel these requests use: the container's own layer (``podman diff``)
must gain no Numba cache file, which a kernel compiled at run time would write.
"""
from __future__ import annotations

import io
import json
import re
import time
import tomllib

import httpx
import pytest
from PIL import Image

from docker_support import MEASURED, ROOT, Container
from service_support import DATA

FRAME = {"resolution": 64, "width": 64, "height": 48}


def _extras_only() -> list[str]:
    """Distributions of the test and bench extras that are not dependencies: none may be in the image."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    name = lambda req: re.split(r"[\[<>=!~ ;]", req, maxsplit=1)[0].lower()  # noqa: E731
    deps = {name(r) for r in project["dependencies"]}
    extras = {name(r) for group in ("test", "bench") for r in project["optional-dependencies"][group]}
    return sorted(extras - deps)


NOT_IN_IMAGE = _extras_only()


@pytest.fixture(scope="module")
def served(podman, voxcast_image):
    c = Container(podman, voxcast_image, tag="image")
    t0 = time.monotonic()
    c.start()
    try:
        healthy = c.wait_health(timeout=120)
        first = httpx.get(c.url + "/meshes/teapot/frame", timeout=120)  # the service's default frame
        MEASURED["container start to /health s"] = healthy - t0
        MEASURED["first frame after /health s"] = time.monotonic() - healthy
        yield c, first
    finally:
        c.remove()


def _compiled(c: Container) -> list[str]:
    """Numba cache files the container wrote: kernels its image's warm-up had not compiled."""
    return [p for p in c.changed() if p.startswith("/app/numba-cache/") and p.endswith((".nbi", ".nbc"))]


def _png(body: bytes) -> Image.Image:
    assert body[:8] == b"\x89PNG\r\n\x1a\n"
    return Image.open(io.BytesIO(body))


def test_a_fresh_container_serves_health_and_a_first_frame_without_compiling(served):
    c, first = served
    assert httpx.get(c.url + "/health", timeout=10).json()["status"] == "ok"
    assert first.status_code == 200, first.text
    img = _png(first.content)
    assert img.size == (640, 480)
    assert len(img.convert("RGB").getcolors(640 * 480)) > 2  # the teapot, shaded, on the background
    assert _compiled(c) == [], c.logs()


def test_an_upload_and_its_frame_go_to_the_data_volume(served, podman):
    c, _ = served
    body = (DATA / "octagonal_pocket.stl").read_bytes()
    r = httpx.post(c.url + "/meshes", content=body, headers={"Content-Type": "model/stl"}, timeout=120)
    assert r.status_code in (200, 201), r.text
    mid = r.json()["id"]
    f = httpx.get(f"{c.url}/meshes/{mid}/frame", params=FRAME, timeout=120)
    assert f.status_code == 200, f.text
    assert _png(f.content).size == (64, 48)
    # the upload is in the named volume mounted at /data, not in the container's own layer
    mountpoint = podman.out("volume", "inspect", "--format", "{{.Mountpoint}}", c.volume).strip()
    from pathlib import Path
    stored = Path(mountpoint) / "meshes" / f"{mid}.stl"
    assert stored.read_bytes() == body
    assert not [p for p in c.changed() if p.startswith("/data")]
    assert "/data" in json.loads(podman.out("image", "inspect", "--format", "{{json .Config.Volumes}}",
                                            c.image))
    assert _compiled(c) == [], c.logs()


def test_the_cli_inside_the_image_renders_the_services_bytes(served):
    c, _ = served
    help_ = c.exec("voxcast", "--help")
    assert help_.returncode == 0, help_.stderr.decode()
    assert b"render" in help_.stdout
    out = c.exec("voxcast", "render", "teapot", "-o", "/tmp/teapot.png", "-r", str(FRAME["resolution"]),
                 "--width", str(FRAME["width"]), "--height", str(FRAME["height"]))
    assert out.returncode == 0, out.stderr.decode()
    png = c.exec("cat", "/tmp/teapot.png").stdout
    http = httpx.get(c.url + "/meshes/teapot/frame", params=FRAME, timeout=120)
    assert http.status_code == 200
    assert png == http.content
    assert _compiled(c) == [], c.logs()


def test_every_process_runs_as_the_non_root_user_and_owns_data(served, podman):
    c, _ = served
    assert podman.out("image", "inspect", "--format", "{{.Config.User}}", c.image).strip() == "voxcast"
    users = podman.out("top", c.name, "user", "args").splitlines()[1:]
    assert users and all(line.split()[0] == "voxcast" for line in users), users
    ident = c.exec("sh", "-c", "id -u; stat -c %U /data; test -w /data && echo writable")
    assert ident.stdout.decode().split() == ["1000", "voxcast", "writable"], ident


def test_the_images_healthcheck_passes(served, podman):
    c, _ = served
    health = podman.run("healthcheck", "run", c.name, check=False, timeout=60)
    assert health.returncode == 0, (health.stdout + health.stderr).decode()


def test_the_image_holds_no_test_extra_build_tree_or_cache(podman, voxcast_image):
    found = podman.run("run", "--rm", "--user", "root", voxcast_image, "python", "-c",
                       "import importlib.metadata as m, os, sys; "
                       f"print([d for d in {NOT_IN_IMAGE!r} if d in {{x.metadata['Name'].lower() for x in m.distributions()}}]); "
                       "print([p for p in ('/src', '/root/.cache', '/app/build', '/tmp/pip') if os.path.exists(p)]); "
                       "print(sorted(os.listdir('/var/lib/apt/lists')) if os.path.isdir('/var/lib/apt/lists') else []); "
                       "print(len([f for f in os.listdir('/app/numba-cache/' + os.listdir('/app/numba-cache')[0])]))",
                       timeout=120).stdout.decode().splitlines()
    assert found[:3] == ["[]", "[]", "[]"] or found[2] in ("[]", "['lock', 'partial']", "['partial']"), found
    assert found[0] == "[]" and found[1] == "[]", found
    assert int(found[3]) > 0  # the warm-up's kernels are in the image
    size = podman.size(voxcast_image)
    base = podman.size(podman.base())
    MEASURED["image MB"] = size / 1e6
    MEASURED["image beyond its base MB"] = (size - base) / 1e6


def test_the_dependencies_layer_comes_before_the_sources_and_satisfies_them(podman, voxcast_image):
    """A change to the sources must not re-install the dependencies: their layer is built from
    pyproject.toml alone, below every COPY of the sources, and the sources go in with --no-deps,
    so ``pip check`` is what shows that layer installed every dependency they declare."""
    history = podman.out("history", "--no-trunc", "--format", "{{.CreatedBy}}", voxcast_image).splitlines()[::-1]
    installs = [i for i, h in enumerate(history) if "pip install" in h]
    assert len(installs) == 2, history
    deps, sources = installs
    to_src = [i for i, h in enumerate(history) if "COPY" in h and " in /src/" in h]
    before = [history[i] for i in to_src if i < deps]
    # one file (pyproject.toml) under the dependencies; engine, service and voxcast above them
    assert len(before) == 1 and "COPY file:" in before[0], history
    assert len([i for i in to_src if deps < i < sources and "COPY dir:" in history[i]]) == 3, history
    assert "--no-deps" in history[sources] and "--no-deps" not in history[deps], history
    check = podman.run("run", "--rm", voxcast_image, "python", "-m", "pip", "check", check=False, timeout=120)
    assert check.returncode == 0, (check.stdout + check.stderr).decode()
