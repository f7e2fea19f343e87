"""Shared pieces of the study: where it writes, machine facts, timing, peers, models, the
thesis's cameras.

Timing rule (issue 4): a warm-up call first (JIT compiled, caches warm), then the median
of ``repeats`` calls; every comparison is measured side by side in the same run
(interleaved, so drift hits each contender alike).
"""
from __future__ import annotations

import csv
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import prange

import engine
from engine._numba import parallel_kernel

ROOT = Path(__file__).resolve().parent.parent
THESIS_DIR = Path(__file__).resolve().parent / "thesis"
MODELS_DIR = ROOT / "models"


@dataclass(frozen=True)
class Folders:
    """The report folder (docs/): study.md, the saved results and the figures under it."""

    out: Path

    @property
    def results(self) -> Path:
        return self.out / "results"

    @property
    def img(self) -> Path:
        return self.out / "img"


# ---------------------------------------------------------------- machine and timing

PROBE_WORDS = 1 << 20  # 8 MiB: past the caches, as a large grid's arrays are


@parallel_kernel
def _probe_kernel(table, steps, out):
    """Two chains of dependent, data-driven loads and branches through ``table``, one a thread:
    fixed work whose time rises only when something else shares the cores or the memory."""
    for chain in prange(2):
        x = np.int64(chain * 7919 + 1)
        acc = np.int64(0)
        for _ in range(steps):
            x = (x * 6364136223846793005 + 1442695040888963407) & 0x7FFFFFFFFFFFFFFF
            v = table[(x >> 20) & (table.shape[0] - 1)]
            if v & 1:
                acc += v
            else:
                acc ^= v >> 3
        out[chain] = acc


def host_probe(repeats: int = 5, steps: int = 4_000_000) -> float:
    """Median milliseconds of a fixed two-thread workload (``_probe_kernel``, about 20 ms on
    this VM when quiet): the same figure on a quiet host each time; higher when other
    machines' work shares this VM's cores or memory, which the load average inside it does
    not see. The study records it before and after each experiment."""
    table = np.arange(PROBE_WORDS, dtype=np.int64) * 2654435761
    out = np.zeros(2, np.int64)
    _probe_kernel(table, steps, out)  # compile or load from the cache, start the threads
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _probe_kernel(table, steps, out)
        times.append(time.perf_counter() - t0)
    return 1e3 * median(times)


def cpu_name() -> str:
    """The CPU's model name, with its family, model and last-level cache where Linux tells
    them: hosts of one name ("AMD EPYC") differ by generation, and the study's ratios to
    Open3D moved with them (issue 9's 1024^3 path at ffa95dd: 0.95x on one such host,
    1.06x on another)."""
    name = platform.processor() or "unknown"
    fields = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key in ("model name", "cpu family", "model") and key not in fields:
                fields[key] = value.strip()
            if not line.strip() and fields:  # the first processor's block is enough
                break
    except OSError:
        pass
    name = fields.get("model name", name)
    extra = []
    if "cpu family" in fields and "model" in fields:
        extra.append(f"family {fields['cpu family']} model {fields['model']}")
    caches = sorted(Path("/sys/devices/system/cpu/cpu0/cache").glob("index*"))
    if caches:
        try:
            last = max(caches, key=lambda c: int((c / "level").read_text()))
            extra.append(f"L{(last / 'level').read_text().strip()} {(last / 'size').read_text().strip()}")
        except (OSError, ValueError):
            pass
    return f"{name} ({', '.join(extra)})" if extra else name


def machine_info() -> dict:
    cpu = cpu_name()
    import numba
    info = {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "numba_threads": numba.config.NUMBA_NUM_THREADS,
        "platform": platform.platform(),
    }
    try:
        import trimesh
        info["trimesh"] = trimesh.__version__
    except ImportError:
        info["trimesh"] = "not installed"
    o3d = open3d_module()
    info["open3d"] = o3d.__version__ if o3d is not None else f"unavailable ({OPEN3D_ERROR})"
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "engine"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        info["git"] = (rev or "unknown") + (" (engine/ has uncommitted changes)" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        info["git"] = "unknown"
    return info


def median(xs):
    return float(statistics.median(xs)) if len(xs) else float("nan")


def interleaved_rounds(contenders: dict, repeats: int) -> dict:
    """Seconds of every round per contender: one warm-up call each, then ``repeats`` rounds,
    each calling every contender once in turn (so round r's times were taken side by side,
    and a ratio of two contenders within one round cancels what drifts between rounds).

    ``contenders`` maps a name to a zero-argument callable. Returns {name: (seconds a round, last)}.
    """
    last = {}
    for name, fn in contenders.items():
        last[name] = fn()  # warm-up (compile, caches)
    times = {name: [] for name in contenders}
    for _ in range(repeats):
        for name, fn in contenders.items():
            t0 = time.perf_counter()
            last[name] = fn()
            times[name].append(time.perf_counter() - t0)
    return {name: (times[name], last[name]) for name in contenders}


def medians(rounds: dict) -> dict:
    """{name: (median seconds, last)} of ``interleaved_rounds``' {name: (seconds a round, last)}."""
    return {name: (median(ts), last) for name, (ts, last) in rounds.items()}


def interleaved(contenders: dict, repeats: int) -> dict:
    """Median seconds per contender of ``interleaved_rounds``: {name: (median, last)}."""
    return medians(interleaved_rounds(contenders, repeats))


# ---------------------------------------------------------------- peers

OPEN3D_ERROR = ""
_O3D = "unset"


def open3d_module():
    """open3d, or None (the reason is kept in OPEN3D_ERROR for the report)."""
    global _O3D, OPEN3D_ERROR
    if _O3D == "unset":
        try:
            import open3d  # noqa: F401
            _O3D = open3d
        except Exception as exc:  # ImportError, or a missing system library (OSError)
            _O3D = None
            OPEN3D_ERROR = f"{type(exc).__name__}: {exc}".splitlines()[0][:160]
    return _O3D


class MeshRaycaster:
    """Exact ray-triangle first hits on the original mesh: Open3D's RaycastingScene when
    installed, else trimesh's embree intersector, else trimesh's pure ray_triangle (which
    needs rtree), else a brute-force Moller-Trumbore in NumPy (O(rays x triangles): for the
    tests' tiny frames on a machine with neither, as CI's test extra installs)."""

    def __init__(self, triangles: np.ndarray):
        self.triangles = triangles
        o3d = open3d_module()
        self.backend = None
        verts = triangles.reshape(-1, 3)
        faces = np.arange(len(verts), dtype=np.uint32).reshape(-1, 3)
        if o3d is not None:
            self.scene = o3d.t.geometry.RaycastingScene()
            self.scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)),
                                     o3d.core.Tensor(faces))
            self.backend = f"open3d {o3d.__version__} RaycastingScene"
            return
        import trimesh
        mesh = trimesh.Trimesh(verts, faces.astype(np.int64), process=False)
        try:
            from trimesh.ray.ray_pyembree import RayMeshIntersector
            self.inter = RayMeshIntersector(mesh)
            self.backend = "trimesh + embree"
        except Exception:
            try:
                import rtree  # noqa: F401  (trimesh's ray_triangle needs it, at its first cast)
                from trimesh.ray.ray_triangle import RayMeshIntersector
                self.inter = RayMeshIntersector(mesh)
                self.backend = "trimesh ray_triangle"
            except ImportError:
                self.backend = "numpy brute force"

    def hits(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t, triangle index) of each ray's first hit (directions unit length), (inf, -1) on a miss."""
        if hasattr(self, "scene"):
            import open3d as o3d
            rays = o3d.core.Tensor(np.hstack([origins, directions]).astype(np.float32))
            ans = self.scene.cast_rays(rays)
            t = ans["t_hit"].numpy().astype(np.float64)
            tri = ans["primitive_ids"].numpy().astype(np.int64)
            tri[~np.isfinite(t)] = -1
            return t, tri
        if not hasattr(self, "inter"):
            return _brute_force_hits(self.triangles, origins, directions)
        loc, ray_idx, tri_idx = self.inter.intersects_location(origins, directions, multiple_hits=False)
        t = np.full(len(origins), np.inf)
        tri = np.full(len(origins), -1, np.int64)
        if len(ray_idx):
            t[ray_idx] = np.einsum("ij,ij->i", loc - origins[ray_idx], directions[ray_idx])
            tri[ray_idx] = tri_idx
        return t, tri

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """t of the first hit (directions unit length), inf on a miss."""
        if hasattr(self, "scene"):  # t alone: Open3D need not copy the triangle ids out
            import open3d as o3d
            rays = o3d.core.Tensor(np.hstack([origins, directions]).astype(np.float32))
            return self.scene.cast_rays(rays)["t_hit"].numpy().astype(np.float64)
        return self.hits(origins, directions)[0]


def _brute_force_hits(triangles: np.ndarray, origins: np.ndarray, directions: np.ndarray,
                      chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(t, triangle index) of each ray's first hit by Moller-Trumbore against every triangle,
    (inf, -1) on a miss; edges and vertices count as hits. Cost: rays x triangles."""
    v0 = triangles[:, 0]
    e1 = triangles[:, 1] - v0
    e2 = triangles[:, 2] - v0
    t_out = np.full(len(origins), np.inf)
    tri_out = np.full(len(origins), -1, np.int64)
    for a in range(0, len(origins), chunk):
        o = origins[a:a + chunk, None, :]
        d = directions[a:a + chunk, None, :]
        p = np.cross(d, e2)
        det = np.einsum("rtk,tk->rt", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - v0
            u = np.einsum("rtk,rtk->rt", s, p) * inv
            q = np.cross(s, e1)
            v = np.einsum("rtk,rtk->rt", np.broadcast_to(d, q.shape), q) * inv
            t = np.einsum("tk,rtk->rt", e2, q) * inv
        ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        t = np.where(ok, t, np.inf)
        best = np.argmin(t, axis=1)
        tb = t[np.arange(len(t)), best]
        t_out[a:a + chunk] = tb
        tri_out[a:a + chunk] = np.where(np.isfinite(tb), best, -1)
    return t_out, tri_out


# ---------------------------------------------------------------- models

def rotate_x_minus_90(tris: np.ndarray) -> np.ndarray:
    """(x, y, z) -> (x, z, -y): the thesis's -90 degree turn about x (z-up models to y-up)."""
    out = np.empty_like(tris)
    out[..., 0] = tris[..., 0]
    out[..., 1] = tris[..., 2]
    out[..., 2] = -tris[..., 1]
    return out


def box_triangles(lo, hi) -> np.ndarray:
    """12 outward triangles of the closed box [lo, hi]."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], float)
    f = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4),
         (3, 7, 6), (3, 6, 2), (0, 4, 7), (0, 7, 3), (1, 2, 6), (1, 6, 5)]
    return v[np.array(f)]


def procedural_city(blocks: int = 24, seed: int = 7) -> np.ndarray:
    """A city of boxes, y up: a ground slab, ``blocks``^2 lots with towers of log-normal
    height, some with a second, narrower tier and a thin antenna. Deterministic (seeded).
    Like the thesis's city it spreads through space and subdivides a lot."""
    rng = np.random.default_rng(seed)
    lot = 10.0
    size = blocks * lot
    boxes = [((0.0, -1.0, 0.0), (size, 0.0, size))]
    for i in range(blocks):
        for j in range(blocks):
            if rng.random() < 0.12:
                continue  # a park
            w = rng.uniform(4.0, 8.5)
            d = rng.uniform(4.0, 8.5)
            h = float(np.clip(rng.lognormal(2.3, 0.7), 2.0, 120.0))
            x0 = i * lot + (lot - w) / 2
            z0 = j * lot + (lot - d) / 2
            boxes.append(((x0, 0.0, z0), (x0 + w, h, z0 + d)))
            if h > 25 and rng.random() < 0.6:
                s = rng.uniform(0.4, 0.7)
                cx, cz = x0 + w / 2, z0 + d / 2
                h2 = h + rng.uniform(5, 25)
                boxes.append(((cx - s * w / 2, h, cz - s * d / 2), (cx + s * w / 2, h2, cz + s * d / 2)))
                if rng.random() < 0.5:
                    boxes.append(((cx - 0.15, h2, cz - 0.15), (cx + 0.15, h2 + rng.uniform(4, 15), cz + 0.15)))
    return np.concatenate([box_triangles(lo, hi) for lo, hi in boxes])


@dataclass
class Model:
    name: str
    mesh: "engine.Mesh"
    path_file: str       # camera path (bench/thesis/camera_path_<name>.txt)
    source: str


def load_models(names: list[str], models_dir: str | None = None) -> list[Model]:
    """The study's models. ``city`` is the procedural city; ``city-thesis`` is the thesis's
    city.stl, found only in ``models_dir`` (never shipped)."""
    out = []
    for name in names:
        if name == "bunny":
            m = engine.load_mesh(MODELS_DIR / "bunny.stl")
            out.append(Model("bunny", m, "bunny", "models/bunny.stl"))
        elif name == "teapot":
            m = engine.load_mesh(MODELS_DIR / "teapot.stl")
            m = engine.Mesh(rotate_x_minus_90(m.triangles), name="teapot")
            out.append(Model("teapot", m, "teapot", "models/teapot.stl, rotated -90 about x"))
        elif name == "menger":
            m = engine.load_mesh(MODELS_DIR / "menger.stl")
            m = engine.Mesh(rotate_x_minus_90(m.triangles), name="menger")
            out.append(Model("menger", m, "cube", "models/menger.stl (level 3), rotated -90 about x"))
        elif name == "city":
            m = engine.Mesh(procedural_city(), name="city")
            out.append(Model("city", m, "city", "procedural city of boxes (bench.common.procedural_city)"))
        elif name == "city-thesis":
            if not models_dir:
                continue
            p = Path(models_dir) / "city.stl"
            if not p.exists():
                continue
            m = engine.load_mesh(p)
            m = engine.Mesh(rotate_x_minus_90(m.triangles), name="city-thesis")
            out.append(Model("city-thesis", m, "city", f"{p} (the thesis's city.stl, not shipped), rotated -90 about x"))
        else:
            raise ValueError(f"unknown model {name!r}")
    return out


# ---------------------------------------------------------------- the thesis's cameras

def read_path(name: str) -> np.ndarray:
    """Waypoints (n, 5): x y z (fractions of the grid size), pitch, yaw (degrees)."""
    return np.loadtxt(THESIS_DIR / f"camera_path_{name}.txt", ndmin=2)


def path_poses(name: str, count: int) -> np.ndarray:
    """``count`` poses spread evenly over the path's waypoint sequence: waypoints and points
    linearly interpolated between neighbours (angles along the shorter arc)."""
    wp = read_path(name)
    out = []
    for s in np.linspace(0, len(wp) - 1, count, endpoint=False):
        i = int(math.floor(s))
        f = s - i
        a, b = wp[i], wp[min(i + 1, len(wp) - 1)]
        p = a + f * (b - a)
        for k in (3, 4):
            delta = (b[k] - a[k] + 180.0) % 360.0 - 180.0
            p[k] = a[k] + f * delta
        out.append(p)
    return np.array(out)


def thesis_forward(pitch: float, yaw: float) -> np.ndarray:
    """+z rotated by pitch about -x, then by yaw about -y."""
    p, y = math.radians(pitch), math.radians(yaw)
    f = np.array([0.0, math.sin(p), math.cos(p)])
    # rotation by yaw about -y == rotation by -yaw about +y
    x = f[0] * math.cos(y) - f[2] * math.sin(y)
    z = f[0] * math.sin(y) + f[2] * math.cos(y)
    return np.array([x, f[1], z])


def pose_camera(grid, pose, width: int, height: int) -> "engine.Camera":
    """The engine's camera at a thesis pose for this grid: the eye at the pose's fractions of
    the grid's side, looking along :func:`thesis_forward`, up +y, vertical field of view 60."""
    side = grid.resolution * grid.voxel_size
    eye = grid.origin + pose[:3] * side
    return engine.Camera(eye, eye + thesis_forward(pose[3], pose[4]) * side, up=(0.0, 1.0, 0.0),
                         fov=60.0, width=width, height=height)


def thesis_rows() -> list[dict]:
    with open(THESIS_DIR / "output.csv") as fh:
        return list(csv.DictReader(fh))


def frame_variants() -> list:
    """The structures whose whole frames (engine.render) the study times: every variant but
    the dense array, which the study keeps as experiment 1's traversal baseline."""
    return [v for v in engine.variants() if v.kind != "array"]


def progress(iterable=None, **kw):
    from tqdm import tqdm
    kw.setdefault("file", sys.stderr)
    kw.setdefault("leave", False)
    kw.setdefault("dynamic_ncols", True)
    return tqdm(iterable, **kw)
