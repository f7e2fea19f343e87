"""Build and run docker/'s images with Debian's podman, on a machine that reaches no image registry.

A module with a unique name (not conftest), like tests/service/service_support.py.

Everything this sandbox needs that a normal docker or podman host would not is here, in the
test's own helper, never in docker/:

* No registry is reachable, so ``python:3.11-slim`` (and compose's nginx and MinIO) cannot be
  pulled. A stand-in base is made once: ``debootstrap --variant=minbase bookworm`` with
  Debian's python3 and pip, imported with ``podman import``. Debian marks its Python as
  externally managed (PEP 668), which the official image does not: the base sets
  ``PIP_BREAK_SYSTEM_PACKAGES=1``. It gets the host's CA bundle, so pip inside a build
  reaches the package index exactly as pip on the host does, and apt's "docker-clean"
  setting that the official Debian images carry.
* Builds run with ``--isolation=chroot`` (no runtime needed for RUN steps) and
  ``--pull=never`` (nothing to pull from), in docker format so HEALTHCHECK is kept.
* Containers run with Debian's ``runc``, through a wrapper named ``runc`` that deletes
  ``process.rlimits`` from the OCI spec (``config.json`` for ``create``, the process file for
  ``exec``) before it execs /usr/sbin/runc: this sandbox refuses the runtime's setrlimit
  ("error setting rlimit type 7: operation not permitted"), and crun refuses its hybrid
  cgroups. The wrapper and ``netns = "host"`` are given to podman (and so to podman-compose,
  which runs podman) by a ``containers.conf`` named in ``CONTAINERS_CONF``.
* Host networking, with ports the test picks: podman's CNI bridge here has no DNS plugin
  (compose's service names would not resolve), and the containers then talk over loopback only.

Images are cached in podman's storage under a tag that is a digest of what they are built
from (the recipe below, the build context's files, the base), so a rerun or a second CI run
on the same machine reuses them; a changed source builds a new one and the old tag is removed.
Every wait is bounded.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service_support import free_port, missing  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
PREFIX = "localhost/voxcast-test"        # every image this helper makes is named PREFIX-...
NAME = "voxcast-test"                    # and every container and volume starts with this

#: apt mirror and suite of the stand-in base (the python:3.11-slim of this bookworm machine)
SUITE = "bookworm"
MIRROR = "http://deb.debian.org/debian"
BASE_PACKAGES = "python3,python3-pip,python-is-python3,passwd"
CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")

#: what a run of the helper measured (build and start times, sizes), printed by the tests
MEASURED: dict[str, float] = {}

#: the build context's paths docker/Dockerfile copies, hashed into the image's tag
CONTEXT = ("pyproject.toml", "README.md", ".dockerignore", "engine", "service", "voxcast", "models",
           "docker/Dockerfile")
SKIP_PARTS = {"__pycache__", ".pytest_cache", ".hypothesis"}
SKIP_SUFFIXES = {".pyc", ".nbi", ".nbc"}

# The runtime wrapper (see the module docstring). A plain script: podman runs it for every
# create, start, exec, kill and delete.
RUNC_WRAPPER = """#!{python} -S
import json, os, sys
args = sys.argv[1:]
def strip(path, in_process):
    with open(path) as f:
        spec = json.load(f)
    if (spec.get("process", {{}}) if in_process else spec).pop("rlimits", None) is not None:
        with open(path, "w") as f:
            json.dump(spec, f)
for i, a in enumerate(args[:-1]):
    if a in ("--bundle", "-b"):
        strip(os.path.join(args[i + 1], "config.json"), True)
    elif a in ("--process", "-p"):
        strip(args[i + 1], False)
os.execv("/usr/sbin/runc", ["/usr/sbin/runc", *args])
"""

CONTAINERS_CONF = """[containers]
netns = "host"
[engine]
runtime = "runc"
[engine.runtimes]
runc = ["{wrapper}"]
"""

# The stand-ins for compose's nginx:1.27 and MinIO, on the same base: Debian's nginx, and
# moto's S3 server (the endpoint tests/replicas uses).
NGINX_RECIPE = """ARG BASE
FROM ${BASE}
RUN apt-get update && apt-get install -y --no-install-recommends nginx \\
    && apt-get clean && rm -rf /var/lib/apt/lists/* \\
    && ln -sf /dev/stdout /var/log/nginx/access.log && ln -sf /dev/stderr /var/log/nginx/error.log
CMD ["nginx", "-g", "daemon off;"]
"""
MOTO_RECIPE = """ARG BASE
FROM ${BASE}
RUN python -m pip install --no-cache-dir "moto[server]>=5.2" && rm -rf /root/.cache
CMD ["moto_server", "-H", "127.0.0.1", "-p", "9000"]
"""


def require_tools() -> None:
    """Skip (fail under CI) without podman, debootstrap and Debian's runc, or without root
    (debootstrap and podman's storage in /var/lib/containers need it)."""
    for tool, path in (("podman", shutil.which("podman")), ("debootstrap", shutil.which("debootstrap")),
                       ("runc", "/usr/sbin/runc" if os.path.exists("/usr/sbin/runc") else None)):
        if not path:
            missing(tool, "apt-get install podman debootstrap runc")
    if os.geteuid() != 0:
        missing("root", "the container tests build a Debian base with debootstrap, which needs root")


class Podman:
    """podman with this sandbox's runtime wrapper and host networking (see the module docstring)."""

    def __init__(self, workdir: Path):
        workdir.mkdir(parents=True, exist_ok=True)
        wrapper = workdir / "runc"
        wrapper.write_text(RUNC_WRAPPER.format(python=sys.executable))
        wrapper.chmod(0o755)
        conf = workdir / "containers.conf"
        conf.write_text(CONTAINERS_CONF.format(wrapper=wrapper))
        self.env = dict(os.environ, CONTAINERS_CONF=str(conf))
        self.workdir = workdir

    def run(self, *args: str, timeout: float = 120, check: bool = True, input: bytes | None = None,
            cwd: Path | None = None) -> subprocess.CompletedProcess:
        p = subprocess.run(["podman", *args], env=self.env, capture_output=True, timeout=timeout,
                           input=input, cwd=cwd)
        if check and p.returncode != 0:
            raise AssertionError(f"podman {' '.join(args)} exited {p.returncode}:\n"
                                 f"{p.stdout.decode(errors='replace')[-3000:]}\n{p.stderr.decode(errors='replace')[-3000:]}")
        return p

    def out(self, *args: str, timeout: float = 120) -> str:
        return self.run(*args, timeout=timeout).stdout.decode()

    def exists(self, image: str) -> bool:
        return self.run("image", "exists", image, check=False).returncode == 0

    def drop_other_tags(self, repo: str, keep: str) -> None:
        """Remove this helper's images of ``repo`` but ``keep`` (built from older sources).

        ``rmi`` also prunes the removed image's own intermediate layers, but not those it shares
        with ``keep`` (they have a child): the dependencies' layer of docker/Dockerfile stays in
        the layer cache for the next source change (checked: removing a rebuilt image's tag
        removed its 13 own layers and kept the dependencies' layer)."""
        for line in self.out("images", "--format", "{{.Repository}}:{{.Tag}}", repo).split():
            if line != keep and line.startswith(PREFIX):
                self.run("rmi", "-f", line, check=False)

    def size(self, image: str) -> int:
        return int(self.out("image", "inspect", "--format", "{{.Size}}", image).strip())

    # -- images ----------------------------------------------------------------------------

    def base(self) -> str:
        """The stand-in for python:3.11-slim, made once per recipe (a few minutes, most of it
        debootstrap's downloads)."""
        key = _digest([SUITE, MIRROR, BASE_PACKAGES, CA_BUNDLE.read_bytes(), RUNC_WRAPPER])
        tag = f"{PREFIX}-base:{key}"
        if self.exists(tag):
            return tag
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="voxcast-base-", dir="/var/tmp") as tmp:
            rootfs = Path(tmp) / "rootfs"
            p = subprocess.run(["debootstrap", "--variant=minbase", f"--include={BASE_PACKAGES}", SUITE,
                                str(rootfs), MIRROR], capture_output=True, timeout=1200)
            assert p.returncode == 0, p.stdout.decode()[-3000:] + p.stderr.decode()[-3000:]
            shutil.rmtree(rootfs / "var/cache/apt/archives", ignore_errors=True)
            (rootfs / "var/cache/apt/archives/partial").mkdir(parents=True)
            for lists in (rootfs / "var/lib/apt/lists").glob("*_*"):
                lists.unlink()
            shutil.copyfile(CA_BUNDLE, rootfs / "etc/ssl/certs/ca-certificates.crt")
            # what the official Debian images set: apt keeps no .debs or package caches in a layer
            (rootfs / "etc/apt/apt.conf.d/docker-clean").write_text(
                'DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/*.bin || true"; };\n'
                'Binary::apt::APT::Keep-Downloaded-Packages "false";\n')
            tar = subprocess.Popen(["tar", "-C", str(rootfs), "-c", "."], stdout=subprocess.PIPE)
            try:
                imp = subprocess.run(
                    ["podman", "import",
                     "--change", "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
                     "--change", "ENV LANG=C.UTF-8", "--change", "ENV PIP_BREAK_SYSTEM_PACKAGES=1",
                     "--change", 'CMD ["python3"]', "-", tag],
                    stdin=tar.stdout, env=self.env, capture_output=True, timeout=600)
            finally:
                tar.stdout.close()
                tar.wait(60)
            assert imp.returncode == 0, imp.stderr.decode()[-3000:]
        MEASURED["base creation s"] = time.perf_counter() - t0
        self.drop_other_tags(f"{PREFIX}-base", tag)
        return tag

    def build(self, name: str, dockerfile: Path, context: Path, key_parts: list, base: str,
              timeout: float = 1800) -> str:
        """``podman build`` of ``dockerfile`` on ``base``, tagged by a digest of ``key_parts``
        and the base (an existing tag is reused). Returns the tag."""
        tag = f"{PREFIX}-{name}:{_digest([*key_parts, base])}"
        if self.exists(tag):
            MEASURED[f"{name} build s (cached)"] = 0.0
            return tag
        t0 = time.perf_counter()
        out = self.run("build", "--isolation=chroot", "--pull=never", "--format", "docker",
                       "--build-arg", f"BASE={base}", "-f", str(dockerfile), "-t", tag, str(context),
                       timeout=timeout, cwd=context)
        MEASURED[f"{name} build s"] = time.perf_counter() - t0
        # podman's layer cache (--layers, its default): a source change must find the
        # dependencies' layer there (docker/Dockerfile), which this count shows
        log = (out.stdout + out.stderr).decode(errors="replace")
        MEASURED[f"{name} build steps from the layer cache"] = f"{log.count('--> Using cache')} of {log.count('STEP ')}"
        self.drop_other_tags(f"{PREFIX}-{name}", tag)
        return tag

    def voxcast_image(self) -> str:
        base = self.base()
        return self.build("voxcast", DOCKER / "Dockerfile", ROOT, [context_digest()], base)

    def recipe_image(self, name: str, recipe: str) -> str:
        base = self.base()
        folder = self.workdir / name
        folder.mkdir(exist_ok=True)
        (folder / "Containerfile").write_text(recipe)
        return self.build(name, folder / "Containerfile", folder, [recipe], base, timeout=900)


def context_digest() -> str:
    """A digest of the files docker/Dockerfile builds from (the build context, less what
    .dockerignore leaves out of it that can appear in a checkout)."""
    h = hashlib.sha256()
    for top in CONTEXT:
        path = ROOT / top
        files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
        for f in files:
            rel = f.relative_to(ROOT)
            if SKIP_PARTS & set(rel.parts) or f.suffix in SKIP_SUFFIXES:
                continue
            h.update(rel.as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _digest(parts: list) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else str(p).encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


class Container:
    """One detached container of an image, on the host network with its own port and a named
    volume at /data; removed (with its volume) by :meth:`remove`."""

    def __init__(self, podman: Podman, image: str, env: dict[str, str] | None = None, tag: str = "c"):
        self.podman = podman
        self.image = image
        self.port = free_port()
        self.name = f"{NAME}-{tag}-{os.getpid()}-{self.port}"
        self.volume = f"{self.name}-data"
        self.env = {"PORT": str(self.port), **(env or {})}
        self.url = f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        args = ["run", "-d", "--name", self.name, "-v", f"{self.volume}:/data"]
        for k, v in self.env.items():
            args += ["-e", f"{k}={v}"]
        self.podman.run(*args, self.image, timeout=120)

    def running(self) -> bool:
        p = self.podman.run("inspect", "--format", "{{.State.Running}}", self.name, check=False)
        return p.stdout.decode().strip() == "true"

    def wait_health(self, timeout: float = 120) -> float:
        """Wait until /health answers 200; returns the monotonic time it first did."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/health", timeout=2).status_code == 200:
                    return time.monotonic()
            except httpx.TransportError:
                pass
            assert self.running(), f"container {self.name} exited:\n{self.logs()}"
            time.sleep(0.05)  # polling interval of a bounded wait, not synchronisation by time
        raise AssertionError(f"/health did not answer within {timeout} s:\n{self.logs()}")

    def logs(self) -> str:
        p = self.podman.run("logs", self.name, check=False)
        return (p.stdout + p.stderr).decode(errors="replace")[-6000:]

    def exec(self, *cmd: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return self.podman.run("exec", self.name, *cmd, timeout=timeout, check=False)

    def changed(self) -> list[str]:
        """Paths ``podman diff`` reports changed in the container's own layer."""
        return _diff_paths(self.podman.out("diff", "--format", "json", self.name))

    def remove(self) -> None:
        self.podman.run("rm", "-f", "-v", "-t", "5", self.name, check=False, timeout=60)
        self.podman.run("volume", "rm", "-f", self.volume, check=False, timeout=60)


def _diff_paths(text: str) -> list[str]:
    data = json.loads(text or "{}")
    if isinstance(data, dict):  # {"changed": [...], "added": [...], "deleted": [...]}
        return sorted(p for paths in data.values() for p in (paths or []))
    return sorted(d.get("path", str(d)) if isinstance(d, dict) else str(d) for d in data)
