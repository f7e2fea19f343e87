"""docker/compose.yaml brought up by podman-compose, as ``docker compose up`` would bring it up.

The test's copy of the file swaps what this machine cannot have for stand-ins, and nothing else:
* the images it cannot pull: Debian's nginx for nginx:1.27, moto's S3 server for MinIO
  (and for minio/mc, which makes the bucket), built on the local base (docker_support);
* host networking, each container on a port of the test's (docker_support says why): so
  compose's one ``voxcast`` service with ``deploy.replicas: 3`` (three containers on one
  port, told apart by compose's DNS) becomes three services made from its definition, each
  with its own PORT, and nginx's ``server voxcast:8000`` becomes those three loopback servers
  (the rest of docker/nginx.conf, its retry settings included, is used as it is);
* podman-compose does not wait for ``condition: service_healthy`` on podman < 4.6, and its
  wait for ``service_completed_successfully`` never ends on podman 4.3 (see ``_stand_in``):
  the bucket maker retries until the endpoint answers, and the test waits for every /health
  and for the bucket maker's exit.
Every wait is bounded, and ``down -v`` runs whatever happens.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import yaml

from docker_support import DOCKER, MEASURED, MOTO_RECIPE, NAME, NGINX_RECIPE, ROOT
from service_support import DATA, free_port, missing

PROJECT = f"{NAME}-compose"
FRAME = {"resolution": 32, "width": 48, "height": 36, "structure": "k3tree"}
REPLICAS = 3

# what minio-init does (``mc mb --ignore-existing local/voxcast``), with boto3 against moto
MAKE_BUCKET = """
import sys, time, boto3
s3 = boto3.client("s3", endpoint_url=sys.argv[1], aws_access_key_id="voxcast",
                  aws_secret_access_key="change-me-please", region_name="us-east-1")
for _ in range(120):
    try:
        s3.create_bucket(Bucket="voxcast")
        break
    except s3.exceptions.BucketAlreadyOwnedByYou:
        break
    except Exception as e:  # the endpoint not up yet
        err = e
        time.sleep(0.5)
else:
    sys.exit(f"no bucket: {err}")
"""
HEALTH = "import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=4)"


def _compose_cmd() -> list[str]:
    try:
        import podman_compose  # noqa: F401
    except ImportError:
        missing("podman-compose", "pip install -e '.[test]'")
    return [sys.executable, "-m", "podman_compose"]


def _nginx_conf(ports: list[int], listen: int) -> str:
    conf = (DOCKER / "nginx.conf").read_text()
    assert conf.count("server voxcast:8000;") == 1 and conf.count("listen 8000;") == 1, \
        "docker/nginx.conf changed shape: update the compose test's stand-in"
    servers = "\n        ".join(f"server 127.0.0.1:{p};" for p in ports)
    return conf.replace("server voxcast:8000;", servers).replace("listen 8000;", f"listen 127.0.0.1:{listen};")


def _stand_in(images: dict[str, str], s3_port: int, ports: list[int], nginx_conf: Path) -> dict:
    """docker/compose.yaml with the swaps of the module docstring, and nothing else changed.
    (Written out as one file: podman-compose's !override and !reset tags on mappings fail in
    its own parser, so an override file could not replace depends_on or healthcheck.)"""
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = compose["services"]
    endpoint = f"http://127.0.0.1:{s3_port}"
    services["minio"].update(image=images["moto"], network_mode="host",
                             command=["moto_server", "-H", "127.0.0.1", "-p", str(s3_port)],
                             healthcheck={"test": ["CMD", "python", "-c", HEALTH, endpoint], "interval": "2s"})
    services["minio-init"].update(image=images["moto"], network_mode="host",
                                  entrypoint=["python", "-c", MAKE_BUCKET, endpoint])
    vox = services.pop("voxcast")
    assert vox["deploy"]["replicas"] == REPLICAS
    # podman 4.3's `podman wait --condition=stopped`, which podman-compose runs for
    # service_completed_successfully, never matches an exited container: the replicas wait for
    # the endpoint's start instead (and answer 503 until the bucket exists; the test waits for
    # the bucket maker's exit)
    assert vox["depends_on"] == {"minio-init": {"condition": "service_completed_successfully"}}
    names = [f"voxcast-{i + 1}" for i in range(REPLICAS)]
    for name, port in zip(names, ports):
        svc = {k: v for k, v in vox.items() if k not in ("build", "deploy")}
        services[name] = dict(svc, image=images["voxcast"], network_mode="host",
                              depends_on={"minio": {"condition": "service_started"}},
                              environment={**vox["environment"], "AWS_ENDPOINT_URL": endpoint, "PORT": str(port)})
    nginx = services["nginx"]
    assert nginx["depends_on"] == {"voxcast": {"condition": "service_healthy"}}
    nginx.pop("ports")  # host network: it listens on the test's port itself
    nginx.update(image=images["nginx"], network_mode="host",
                 volumes=[f"{nginx_conf}:/etc/nginx/nginx.conf:ro"],
                 depends_on={n: {"condition": "service_started"} for n in names})
    return compose


class Stack:
    def __init__(self, podman, files: list[Path]):
        self.podman = podman
        self.cmd = [*_compose_cmd(), "-p", PROJECT, *sum((["-f", str(f)] for f in files), [])]

    def compose(self, *args: str, timeout: float = 300, check: bool = True) -> subprocess.CompletedProcess:
        p = subprocess.run([*self.cmd, *args], env=self.podman.env, capture_output=True, timeout=timeout, cwd=ROOT)
        if check:
            assert p.returncode == 0, (p.stdout + p.stderr).decode(errors="replace")[-4000:]
        return p

    def containers(self) -> list[str]:
        return self.podman.out("ps", "-a", "--filter", f"label=io.podman.compose.project={PROJECT}",
                               "--format", "{{.Names}}").split()

    def objects(self) -> dict[str, set[str]]:
        """Every container, volume (named or anonymous), pod and network podman has."""
        p = self.podman
        return {kind: set(p.out(*cmd, "--format", "{{.Name}}" if kind != "containers" else "{{.Names}}").split())
                for kind, cmd in (("containers", ("ps", "-a")), ("volumes", ("volume", "ls")),
                                  ("pods", ("pod", "ls")), ("networks", ("network", "ls")))}

    def logs(self) -> str:
        return "\n".join(f"--- {c}\n" + (lambda r: (r.stdout + r.stderr).decode(errors="replace")[-1500:])(
            self.podman.run("logs", c, check=False)) for c in self.containers())


def _wait_health(url: str, timeout: float, stack: Stack) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/health", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)  # polling interval of a bounded wait
    raise AssertionError(f"{url}/health did not answer within {timeout} s\n{stack.logs()}")


@pytest.fixture(scope="module")
def stack(podman, voxcast_image, tmp_path_factory):
    images = {"voxcast": voxcast_image, "nginx": podman.recipe_image("nginx", NGINX_RECIPE),
              "moto": podman.recipe_image("moto", MOTO_RECIPE)}
    tmp = tmp_path_factory.mktemp("compose")
    s3_port, nginx_port = free_port(), free_port()
    ports = [free_port() for _ in range(REPLICAS)]
    conf = tmp / "nginx.conf"
    conf.write_text(_nginx_conf(ports, nginx_port))
    stand_in = tmp / "compose.yaml"
    stand_in.write_text(yaml.safe_dump(_stand_in(images, s3_port, ports, conf), sort_keys=False))
    s = Stack(podman, [stand_in])
    s.compose("down", "-v", check=False)  # what an interrupted earlier run left
    s.before = s.objects()
    t0 = time.monotonic()
    try:
        s.compose("up", "-d", timeout=600)
        s.replicas = [f"http://127.0.0.1:{p}" for p in ports]
        s.nginx = f"http://127.0.0.1:{nginx_port}"
        for url in [*s.replicas, s.nginx]:
            _wait_health(url, 180, s)
        MEASURED["compose up to every /health s"] = time.monotonic() - t0
        yield s
    finally:
        t1 = time.monotonic()
        anonymous = _anonymous_volumes(s)  # none once test_down_leaves_nothing_behind has run
        s.down = s.compose("down", "-v", check=False, timeout=300)
        if anonymous:
            podman.run("volume", "rm", "-f", *anonymous, check=False)
        MEASURED["compose down -v s"] = time.monotonic() - t1
        for c in s.containers():  # should be none (test_down_leaves_nothing checks); never leave one
            podman.run("rm", "-f", c, check=False)


def test_the_bucket_maker_succeeded_and_every_replica_uses_the_bucket(stack):
    init = [c for c in stack.containers() if "minio-init" in c]
    assert init, stack.containers()
    deadline = time.monotonic() + 120
    while stack.podman.out("inspect", "--format", "{{.State.Running}}", init[0]).strip() == "true":
        assert time.monotonic() < deadline, stack.logs()
        time.sleep(0.1)  # polling interval of a bounded wait
    code = stack.podman.out("inspect", "--format", "{{.State.ExitCode}}", init[0]).strip()
    assert code == "0", stack.logs()
    assert len([c for c in stack.containers() if "voxcast" in c.replace(PROJECT, "")]) == REPLICAS


def test_an_upload_through_one_replica_gives_the_same_frame_bytes_through_every_path(stack):
    body = b"compose".ljust(80, b" ") + (DATA / "Spider_binary.stl").read_bytes()[80:]
    r = httpx.post(stack.replicas[0] + "/meshes", content=body, headers={"Content-Type": "model/stl"}, timeout=120)
    assert r.status_code in (200, 201), r.text
    mid = r.json()["id"]
    frames, sources = [], []
    for url in [*stack.replicas, *[stack.nginx] * (2 * REPLICAS)]:
        f = httpx.get(f"{url}/meshes/{mid}/frame", params=FRAME, timeout=300)
        assert f.status_code == 200, f.text
        frames.append(f.content)
        sources.append(f.headers.get("X-Grid-Source"))
    assert frames[0][:8] == b"\x89PNG\r\n\x1a\n"
    assert len(set(frames)) == 1
    # one replica voxelized it; the others read that grid from the bucket
    assert sources[:REPLICAS] == ["voxelized"] + ["store"] * (REPLICAS - 1), sources
    stack.mesh = mid


def test_a_replica_stopped_while_requests_flow_costs_no_client_error(stack):
    mid = getattr(stack, "mesh", "teapot")
    answers: list[int | str] = []
    stopped = threading.Event()

    def client():
        # until the replica is down and 30 more requests have gone through; at most 400 or 120 s
        after, deadline = 0, time.monotonic() + 120
        with httpx.Client(timeout=60) as http:
            while len(answers) < 400 and time.monotonic() < deadline and after < 30:
                try:
                    answers.append(http.get(f"{stack.nginx}/meshes/{mid}/frame", params=FRAME).status_code)
                except httpx.HTTPError as e:
                    answers.append(repr(e))
                after += stopped.is_set()

    t = threading.Thread(target=client)
    t.start()
    victim = next(c for c in stack.containers() if c.endswith("voxcast-2_1") or "voxcast-2" in c)
    while len(answers) < 5 and t.is_alive():
        time.sleep(0.01)  # polling interval: a few requests before the stop
    stack.podman.run("stop", "-t", "10", victim, timeout=60)
    stopped.set()
    t.join(150)
    assert not t.is_alive()
    assert stack.podman.out("inspect", "--format", "{{.State.Running}}", victim).strip() == "false"
    assert len(answers) >= 35 and set(answers) == {200}, answers


def _anonymous_volumes(stack) -> set[str]:
    """The volumes podman made for the image's VOLUME /data in the stack's containers."""
    names = set()
    for c in stack.containers():
        mounts = json.loads(stack.podman.out("inspect", "--format", "{{json .Mounts}}", c))
        names |= {m["Name"] for m in mounts if m.get("Type") == "volume" and m.get("Destination") == "/data"
                  and re.fullmatch(r"[0-9a-f]{64}", m.get("Name", ""))}
    return names


def test_down_leaves_nothing_behind(stack):
    # runs last in this module: brings the stack down itself (the fixture's down is then a no-op)
    anonymous = _anonymous_volumes(stack)
    assert len(anonymous) == REPLICAS  # one /data a replica (the nginx and moto stand-ins have none)
    stack.compose("down", "-v", timeout=300)
    after = stack.objects()
    # podman-compose 1.6's down removes containers with `podman rm` (no -v): the anonymous
    # volumes stay, where `docker compose down -v` removes them. Everything else is gone.
    assert after["volumes"] - stack.before["volumes"] == anonymous
    stack.podman.run("volume", "rm", *anonymous)
    assert stack.objects() == stack.before
