"""Secondary rays against Embree (issue 27): shadow, ambient-occlusion and depth frames.

Per model, grid and camera (``Camera.framing`` and poses of the thesis's path), 640x480
(``resolution``), every contender on the same work, interleaved in one loop (one warm-up,
then ``repeats`` rounds; medians):

- **voxcast**, per tree structure: whole ``engine.render`` frames of six kinds: ``lambert``
  (a sun, primary rays only), ``shadows`` (the sun's shadows), ``ao`` (16 AO rays a hit),
  ``both``, ``point`` (a point light's shadows instead of the sun's) and ``depth``
  (``mode="depth"``); and each ray kind alone, on the rays the frames cast: ``primary``
  (``engine.cast_camera``, the frame's coarse pass included), ``probe`` (the
  ``offset_origins`` walk of the AO frame: one a hit), ``shadow`` (the sun's, of the
  shadow frame), ``point`` (the point light's) and ``ao`` (of the AO frame). The secondary
  rays are recorded as the frame casts them (``Shading.trace``: origins, directions, tmax,
  exclusive, in grid coordinates) and recast through the public ``engine.cast_grid`` (the AO
  rays through the AO windows, ``engine.window.cast_window_rays``, while ``ao_window`` is on:
  the frames record them with it off, as its kernel makes them itself); their counts are the
  frames' ``stats["rays"]``, checked.
- **Embree doing the same work**: Open3D's ``RaycastingScene`` (Embree) on the original
  triangles, its casts alone on rays prepared beforehand as float32 tensors: ``cast_rays``
  for the camera rays; the secondary rays leave **Embree's own primary hits** (what a mesh
  renderer casts from), 1e-4 of the model's diagonal off the hit triangle along its normal
  (turned to the camera): one ``test_occlusions`` (any hit) ray towards the sun where the
  triangle faces it, one towards the point light (direction = light - origin, tfar = 1)
  where it faces that, and 16 cosine-weighted rays about the normal a hit with tfar = the
  frame's AO radius (8 voxels of that grid, in world units). Embree's frame of a kind is the
  sum, round by round, of its casts' times: ``lambert`` and ``depth`` = ``cast_rays``,
  ``shadows`` = ``cast_rays`` + the sun's occlusions, ``ao`` = ``cast_rays`` + the AO
  occlusions, ``both`` = all three, ``point`` = ``cast_rays`` + the point light's.

A frame's ratio is Embree's time over voxcast's (above 1: voxcast faster), the mean over the
path's poses for the path camera. ``report`` lists the issue's targets (a sun-shadow frame
and a 16-AO frame >= 1.5x Embree at every grid, depth frames >= 1.5x at 512^3 and 1024^3,
on both cameras and both trees) as met / not met from the saved figures.
"""
from __future__ import annotations

import gc
import time
from contextlib import contextmanager

import numpy as np

import engine
from engine import effects as _effects
from engine.window import cast_window_rays

from .common import interleaved_rounds, load_models, median, open3d_module, path_poses, pose_camera
from .exp_effects_mesh import MeshTruth, cosine_directions
from .report import f, label, table

NAME = "secondary"
# quick (make bench): the bunny at 256^3 only; full (make study): both models at every grid
_QUICK = {"models": ["bunny"], "grids": [256], "max_grid": {}, "structures": ["octree", "k3tree"],
          "resolution": (640, 480), "poses": 1, "repeats": 2, "ao_samples": 16, "ablation_grids": [256]}
CONFIG = {"quick": _QUICK,
          "full": dict(_QUICK, models=["bunny", "menger"], grids=[256, 512, 1024], repeats=3, ablation_grids=[512])}

SUN = (-0.6, -1.0, -0.5)  # where the sun's light travels (exp_effects_mesh's sun)
POINT_DISTANCE = 0.75     # the point light: this many model diagonals from its centre, towards the sun
EPS = 1e-4                # Embree's secondary origins: this share of the diagonal off the triangle
#: frame kinds, in the tables' order
FRAMES = ("lambert", "shadows", "ao", "both", "point", "depth")
FRAME_TITLES = {"lambert": "primary only (Lambert)", "shadows": "+ sun shadows", "ao": "+ 16 AO rays a pixel",
                "both": "+ both", "point": "point-light shadows", "depth": "depth frame"}
#: ray kinds timed alone, in the tables' order; voxcast's ``probe`` has no Embree counterpart
KINDS = ("primary", "probe", "shadow", "point", "ao")
KIND_TITLES = {"primary": "primary", "probe": "probe", "shadow": "sun shadow", "point": "point shadow",
               "ao": "AO"}
#: Embree's casts each of its frames sums
EMBREE_FRAME = {"lambert": ("primary",), "shadows": ("primary", "shadow"), "ao": ("primary", "ao"),
                "both": ("primary", "shadow", "ao"), "point": ("primary", "point"), "depth": ("primary",)}
#: the frames the ablation renders with each of ``engine.effects.SECONDARY_SPEEDUPS`` off alone
ABLATION_FRAMES = ("shadows", "ao")
#: (frame kind, speed over Embree it must reach, grids it applies to: None for every grid)
TARGETS = (("shadows", 1.5, None), ("ao", 1.5, None), ("depth", 1.5, (512, 1024)))
TARGET_NAMES = {"shadows": "frame with sun shadows", "ao": "frame with 16 AO rays a pixel", "depth": "depth frame"}


# ---------------------------------------------------------------- voxcast's side

def scenes(cam_light, ao_samples: int) -> dict:
    """The shaded frames' scenes: the sun (with and without shadows), AO, both, a point light."""
    S, L = engine.Scene, engine.Light
    sun, sun_sh = L(direction=SUN), L(direction=SUN, shadows=True)
    return {"lambert": S(lights=(sun,)), "shadows": S(lights=(sun_sh,)),
            "ao": S(lights=(sun,), ao_samples=ao_samples), "both": S(lights=(sun_sh,), ao_samples=ao_samples),
            "point": S(lights=(L(position=tuple(cam_light), shadows=True),))}


@contextmanager
def recorded_casts():
    """Every secondary cast a shaded frame makes while inside, as (kind, origins, directions,
    tmax, exclusive) in grid coordinates, appended to the list it yields (copies)."""
    calls = []
    original = _effects.Shading.trace

    def trace(self, kind, origins, directions, tmax, exclusive):
        calls.append((kind, np.array(origins, dtype=np.float64), np.array(directions, dtype=np.float64),
                      tmax, bool(exclusive)))
        return original(self, kind, origins, directions, tmax, exclusive)

    _effects.Shading.trace = trace
    try:
        yield calls
    finally:
        _effects.Shading.trace = original


def frame_casts(s, cam, scene) -> tuple[dict, dict]:
    """({ray kind: [(origins, directions, tmax, exclusive), ...]}, frame.stats["rays"]) of one
    shaded frame's secondary casts; raises if what was recorded is not what the frame counted
    (the engine's passes would then cast some other way and this experiment must follow)."""
    # the AO window (``ao_window``) makes and walks the AO rays in one kernel, with no cast to
    # record: the rays are recorded from the structures' path, the same rays
    with recorded_casts() as calls:
        frame = switched_off("ao_window", lambda: engine.render(s, cam, "shaded", scene))()
    by = {}
    for kind, o, d, tmax, exclusive in calls:
        by.setdefault(kind, []).append((o, d, tmax, exclusive))
    counted = {k: v for k, v in frame.stats["rays"].items() if k != "primary" and v}
    got = {k: sum(len(c[1]) for c in v) for k, v in by.items()}
    if got != counted:
        raise RuntimeError(f"recorded secondary rays {got} differ from the frame's counts {counted}")
    return by, frame.stats["rays"]


def switched_off(switch: str, fn):
    """``fn`` run with the secondary speed-up ``switch`` off (on again after it)."""
    def run():
        _effects.SECONDARY_SPEEDUPS[switch] = False
        try:
            return fn()
        finally:
            _effects.SECONDARY_SPEEDUPS[switch] = True
    return run


def recast(s, casts, windowed: bool = False) -> int:
    """Cast recorded rays again through the public engine.cast_grid (``windowed``: through the
    AO windows, ``engine.window.cast_window_rays``, as the frames walk their AO rays while
    ``ao_window`` is on); the hits in all."""
    hit = 0
    for o, d, tmax, exclusive in casts:
        h = cast_window_rays(s, o, d, exclusive, tmax) if windowed else None
        if h is None:
            h = engine.cast_grid(s, o, d, exclusive=exclusive, tmax=tmax, validate=False)
        hit += int(np.isfinite(h.t).sum())
    return hit


# ---------------------------------------------------------------- Embree's side

def embree_rays(truth, diagonal: float, cam, light, ao_radius: float, ao_samples: int) -> dict:
    """{kind: (origins, directions, tfar)} of the rays a mesh renderer casts for this camera
    (``truth``: an ``exp_effects_mesh.MeshTruth`` of the mesh): the camera rays
    (``primary``), and from its own primary hits, EPS of the model's diagonal off the hit
    triangle (``diagonal``: the model's) along its normal (turned to the camera): towards the sun where the triangle
    faces it (``shadow``), towards the point light ``light`` where it faces that (``point``:
    direction = light - origin, tfar = 1, so the ray ends at the light) and ``ao_samples``
    cosine-weighted directions about the normal a hit (``ao``, tfar = ``ao_radius``)."""
    o, d = cam.rays()
    t, n = truth.first_hits(o, d)
    hit = np.isfinite(t)
    p = o[hit] + t[hit, None] * d[hit] + EPS * diagonal * n[hit]
    n = n[hit]
    toward = -np.asarray(SUN, dtype=np.float64) / np.linalg.norm(SUN)
    sun = n @ toward > 0
    to_point = np.asarray(light, dtype=np.float64)[None, :] - p
    lit = np.einsum("ij,ij->i", n, to_point) > 0
    return {"primary": (o, d, np.inf),
            "shadow": (p[sun], np.repeat(toward[None, :], int(sun.sum()), axis=0), np.inf),
            "point": (p[lit], to_point[lit], 1.0),
            "ao": (np.repeat(p, ao_samples, axis=0), cosine_directions(n, ao_samples, seed=1), float(ao_radius))}


class Embree:
    """Open3D's RaycastingScene on the original triangles and, per camera, the rays it casts
    (``embree_rays``) prepared beforehand as float32 tensors, so that only its casts are timed."""

    def __init__(self, mesh):
        self.truth = MeshTruth(mesh.triangles)
        lo, hi = mesh.bounds
        self.diagonal = float(np.linalg.norm(hi - lo))
        self.scene = self.truth.caster.scene
        self.backend = self.truth.backend

    def prepare(self, cam, light, ao_radius: float, ao_samples: int) -> dict:
        """{kind: (rays tensor, tfar)} for ``cast``, of ``embree_rays``."""
        import open3d as o3d
        return {kind: (o3d.core.Tensor(np.ascontiguousarray(np.hstack([o, d]), dtype=np.float32)), tfar)
                for kind, (o, d, tfar) in embree_rays(self.truth, self.diagonal, cam, light, ao_radius, ao_samples).items()}

    def cast(self, kind, rays, tfar):
        """Embree's answer for prepared rays: first hits (``cast_rays``) for the primary
        rays, any-hit occlusion (``test_occlusions``) up to ``tfar`` for the others."""
        if kind == "primary":
            return self.scene.cast_rays(rays)
        return self.scene.test_occlusions(rays, tfar=tfar)


# ---------------------------------------------------------------- the experiment

def _cameras(model, grid, cfg, w, h):
    cams = [("framing", "framing", engine.Camera.framing(model.mesh.bounds, w, h))]
    for i, pose in enumerate(path_poses(model.path_file, cfg["poses"])):
        cams.append(("path", f"path {i}", pose_camera(grid, pose, w, h)))
    return cams


def point_light(mesh) -> np.ndarray:
    """The point light's world position: POINT_DISTANCE diagonals from the model's centre,
    towards the sun."""
    lo, hi = mesh.bounds
    toward = -np.asarray(SUN, dtype=np.float64) / np.linalg.norm(SUN)
    return 0.5 * (lo + hi) + POINT_DISTANCE * float(np.linalg.norm(hi - lo)) * toward


def run(cfg, models, log, folders) -> dict:
    w, h = cfg["resolution"]
    have = {m.name: m for m in models}
    picked = [have[name] if name in have else load_models([name])[0] for name in cfg["models"]]
    use_embree = open3d_module() is not None
    rows = []
    backend = None
    for model in picked:
        embree = Embree(model.mesh) if use_embree else None
        backend = embree.backend if embree else None
        light = point_light(model.mesh)
        for n in [g for g in cfg["grids"] if g <= cfg["max_grid"].get(model.name, g)]:
            gc.collect()
            t0 = time.perf_counter()
            grid = engine.voxelize(model.mesh, n)
            built = {name: engine.variant(name).build(grid) for name in cfg["structures"]}
            prep = time.perf_counter() - t0
            radius = engine.Scene().ao_radius  # the scenes' AO radius, voxels
            sc = scenes(light, cfg["ao_samples"])
            for camera, pose, cam in _cameras(model, grid, cfg, w, h):
                cont, rays = {}, {}
                for key, s in built.items():
                    casts, counts = {}, {}
                    for frame in ("shadows", "ao", "point"):
                        casts[frame], counts[frame] = frame_casts(s, cam, sc[frame])
                    for frame in FRAMES:
                        if frame == "depth":
                            cont[f"{key}|frame:depth"] = lambda s=s: engine.render(s, cam, "depth")
                        else:
                            cont[f"{key}|frame:{frame}"] = lambda s=s, scene=sc[frame]: engine.render(s, cam, "shaded", scene)
                    kind_casts = {"probe": casts["ao"].get("origin", []), "shadow": casts["shadows"].get("shadow", []),
                                  "point": casts["point"].get("shadow", []), "ao": casts["ao"].get("ao", [])}
                    if n in cfg.get("ablation_grids", ()):  # each speed-up off alone, in the same rounds
                        for switch in _effects.SECONDARY_SPEEDUPS:
                            for frame in ABLATION_FRAMES:
                                cont[f"{key}|off:{switch}:{frame}"] = switched_off(
                                    switch, lambda s=s, scene=sc[frame]: engine.render(s, cam, "shaded", scene))
                    cont[f"{key}|kind:primary"] = lambda s=s: engine.cast_camera(s, cam)
                    rays[f"{key}|kind:primary"] = w * h
                    for kind, cl in kind_casts.items():
                        windowed = kind == "ao" and _effects.SECONDARY_SPEEDUPS["ao_window"]
                        cont[f"{key}|kind:{kind}"] = lambda s=s, cl=cl, w=windowed: recast(s, cl, w)
                        rays[f"{key}|kind:{kind}"] = sum(len(c[1]) for c in cl)
                if embree is not None:
                    prepared = embree.prepare(cam, light, radius * grid.voxel_size, cfg["ao_samples"])
                    for kind, (tensor, tfar) in prepared.items():
                        cont[f"embree|kind:{kind}"] = (lambda kind=kind, tensor=tensor, tfar=tfar:
                                                       embree.cast(kind, tensor, tfar))
                        rays[f"embree|kind:{kind}"] = int(tensor.shape[0])
                res = interleaved_rounds(cont, cfg["repeats"])
                base = {"model": model.name, "grid": n, "width": w, "height": h, "camera": camera, "pose": pose,
                        "voxels": len(grid), "prepare_seconds": prep}
                for k, (rounds, last) in res.items():
                    key, what = k.split("|")
                    row = dict(base, structure=key, what=what, frame_ms=1e3 * median(rounds),
                               round_ms=[1e3 * x for x in rounds])
                    if what.startswith(("frame:", "off:")):
                        row["rays"] = last.stats["rays"]
                    else:
                        row["rays"] = rays[k]
                    rows.append(row)
                if embree is not None:  # Embree's frames: its casts' times summed round by round
                    for frame, kinds in EMBREE_FRAME.items():
                        per = [np.asarray(res[f"embree|kind:{kind}"][0]) for kind in kinds]
                        rounds = [float(x) for x in np.sum(per, axis=0)]
                        rows.append(dict(base, structure="embree", what=f"frame:{frame}",
                                         frame_ms=1e3 * median(rounds), round_ms=[1e3 * x for x in rounds],
                                         rays={kind: rays[f"embree|kind:{kind}"] for kind in kinds}))
                del cont, res
            log(f"secondary: {model.name} {n} done")
            del built, grid
    return {"rows": rows, "backend": backend,
            "scene": {"sun": SUN, "point_distance": POINT_DISTANCE, "ao_radius_voxels": engine.Scene().ao_radius,
                      "eps": EPS}}


# ---------------------------------------------------------------- the report section

def _pick(rows, **sel):
    return [r for r in rows if all(r.get(k) == v for k, v in sel.items())]


def _ms(rows, **sel):
    """Mean over the poses of the median ms of the rows ``sel`` picks (None without any)."""
    xs = [r["frame_ms"] for r in _pick(rows, **sel)]
    return float(np.mean(xs)) if xs else None


def _rays(rows, **sel):
    """Mean rays of the kind-rows ``sel`` picks."""
    xs = [r["rays"] for r in _pick(rows, **sel)]
    return float(np.mean(xs)) if xs else None


def speed(rows, frame, **sel):
    """(Embree's ms / voxcast's ms, voxcast ms, Embree ms, per-round ratios) of a frame kind,
    each the mean over the poses; None where either is missing."""
    ours = _pick(rows, what=f"frame:{frame}", **sel)
    theirs = _pick(rows, what=f"frame:{frame}", **dict(sel, structure="embree"))
    if not ours or not theirs:
        return None
    a, b = _ms(rows, what=f"frame:{frame}", **sel), _ms(rows, what=f"frame:{frame}", **dict(sel, structure="embree"))
    ra = np.mean([r["round_ms"] for r in ours], axis=0)
    rb = np.mean([r["round_ms"] for r in theirs], axis=0)
    rounds = list(rb / ra) if len(ra) == len(rb) else []
    return b / a, a, b, rounds


def _spread(rounds) -> str:
    return f" (rounds {f(min(rounds))}-{f(max(rounds))})" if rounds else ""


def report(page, saved) -> None:
    page.add("## Secondary rays against Embree: shadows, ambient occlusion and depth frames (issue 27)")
    if not (saved and saved.get("rows")):
        page.add("Not measured in this run: the secondary-ray experiment did not run.")
        return
    rows = saved["rows"]
    r0 = rows[0]
    cfg = saved.get("config", {})
    models = list(dict.fromkeys(r["model"] for r in rows))
    grids = sorted({r["grid"] for r in rows})
    trees = [t for t in dict.fromkeys(r["structure"] for r in rows) if t != "embree"]
    backend = saved.get("backend")
    page.add(f"{', '.join(models)}, {r0['width']}x{r0['height']}, `Camera.framing` and "
             f"{cfg.get('poses', '?')} pose{'' if cfg.get('poses') == 1 else 's'} of the thesis's path (mean over them), sun {SUN}, a point light "
             f"{POINT_DISTANCE:g} model diagonals from the centre towards the sun, AO radius "
             f"{f(saved.get('scene', {}).get('ao_radius_voxels'), 1)} voxels; median of "
             f"{cfg.get('repeats', '?')} interleaved rounds after a warm-up, every contender of a camera in the "
             "same rounds. voxcast: whole `engine.render` frames (`shaded`, or `depth`), its secondary rays "
             "from its own hits (the default offset origins: 1 voxel off the surface, probed). Embree doing the same "
             f"work: {backend or 'unavailable (Open3D did not load)'} on the original triangles, its casts only "
             "on rays prepared beforehand: `cast_rays` for the camera rays, then, from its own primary hits "
             f"({EPS:g} of the diagonal off the triangle), `test_occlusions` (any hit) for one ray a hit towards "
             "the sun (where the triangle faces it), one towards the point light (tfar at the light), or 16 "
             "cosine-weighted rays a hit with tfar the same AO radius; its frame is the sum of its casts, round "
             "by round. A cell: Embree's time over voxcast's (above 1: voxcast faster), voxcast's and Embree's "
             "ms." + _probe_note(page.meta))
    head = ["model", "grid", "camera", "structure"] + [FRAME_TITLES[fr] for fr in FRAMES]
    tab = []
    for m, n, cam, t in _cases(rows, models, grids, trees):
        line = [m, f"{n}^3", cam, label(t)]
        for fr in FRAMES:
            sp = speed(rows, fr, model=m, grid=n, camera=cam, structure=t)
            ours = _ms(rows, model=m, grid=n, camera=cam, structure=t, what=f"frame:{fr}")
            line.append(f"**{f(sp[0])}x** ({f(sp[1])} / {f(sp[2])} ms)" if sp else f"{f(ours)} ms")
        tab.append(line)
    page.add(table(head, tab))
    page.add("Each ray kind alone, Mrays/s (rays a frame in brackets), voxcast beside Embree on the rays "
             "of the same camera: `primary` is `engine.cast_camera` (the frame's coarse pass included) / "
             "`cast_rays`; `probe` the offset origins' 1-voxel walk (`offset_origins`, one a hit; Embree needs "
             "none); `sun shadow`, `point shadow` and `AO` the rays the frames cast, recorded and recast "
             "through `engine.cast_grid` / `test_occlusions`.")
    head = ["model", "grid", "camera", "structure"] + [KIND_TITLES[k] for k in KINDS]
    tab = []
    for m, n, cam, t in _cases(rows, models, grids, trees):
        line = [m, f"{n}^3", cam, label(t)]
        for k in KINDS:
            cell = []
            for who in (t, "embree"):
                sel = dict(model=m, grid=n, camera=cam, structure=who, what=f"kind:{k}")
                ms, ry = _ms(rows, **sel), _rays(rows, **sel)
                cell.append(f"{f(ry / ms / 1e3)} ({f(int(round(ry)))})" if ms and ry else "-")
            line.append(" / ".join(cell))
        tab.append(line)
    page.add(table(head, tab))
    _ablation(page, rows, models, grids, trees)
    _targets(page, rows, models, grids, trees, f"{r0['width']}x{r0['height']}")


def _ablation(page, rows, models, grids, trees) -> None:
    """The table of what each secondary speed-up buys: a frame's time with the speed-up off
    alone over its time with every one on (the frame rows), per frame kind."""
    switches = list(dict.fromkeys(r["what"].split(":")[1] for r in rows if r["what"].startswith("off:")))
    if not switches:
        return
    page.add("What each secondary speed-up buys (`engine.effects.SECONDARY_SPEEDUPS`, each a switch that "
             "changes no byte of any frame): a frame's time with that one off over its time with every one on "
             "(above 1: the speed-up saves that share), for the sun-shadow and the AO frame, same rounds as above. "
             "`light_view`: a sun's shadow rays end past their light-view tile's nearest block; `view_cache`: that "
             "view kept on the structure across frames; `fused_launch`: the offset origins' launch points in one "
             "pass; `fused_rays`: the hits' rows and the probe, shadow and AO rays gathered by kernels; "
             "`fused_compose`: the frame composed and rounded straight into its bytes; `ao_window`: the AO rays "
             "made and walked in dense occupancy windows of their origins' blocks of cells (`engine.window`: "
             "the dense array's unit step, a ray's reachable box tested first), not through the structure.")
    head = ["model", "grid", "camera", "structure"] + [f"{sw} ({FRAME_TITLES[fr].lstrip('+ ')})"
                                                       for sw in switches for fr in ABLATION_FRAMES]
    tab = []
    for m, n, cam, t in _cases(rows, models, grids, trees):
        sel = dict(model=m, grid=n, camera=cam, structure=t)
        if not _pick(rows, what=f"off:{switches[0]}:{ABLATION_FRAMES[0]}", **sel):
            continue
        line = [m, f"{n}^3", cam, label(t)]
        for sw in switches:
            for fr in ABLATION_FRAMES:
                on, off = _ms(rows, what=f"frame:{fr}", **sel), _ms(rows, what=f"off:{sw}:{fr}", **sel)
                line.append(f"{f(off / on)}x ({f(off)} ms)" if on and off else "-")
        tab.append(line)
    page.add(table(head, tab))


def _cases(rows, models, grids, trees):
    """(model, grid, camera, tree) of every case the rows measured, in the tables' order."""
    for m in models:
        for n in grids:
            for cam in ("framing", "path"):
                for t in trees:
                    if _pick(rows, model=m, grid=n, camera=cam, structure=t):
                        yield m, n, cam, t


def _probe_note(meta) -> str:
    """The host probe around this section's run (the page's header has every section's)."""
    probe = (meta or {}).get("probe_ms", {}).get(NAME)
    if not probe:
        return ""
    return (f" The host probe read {f(probe[0], 1)} -> {f(probe[1], 1)} ms around this run (about 5 ms on a quiet "
            "host): figures from a busier host are not a quiet host's.")


def _targets(page, rows, models, grids, trees, size) -> None:
    """The issue's target lines (met when every case of the grid reaches the speed), and the
    point light's figures beside the sun's in "What this shows"."""
    for frame, need, only in TARGETS:
        for n in grids:
            if only is not None and n not in only:
                continue
            parts, ok = [], True
            for m in models:
                for cam in ("framing", "path"):
                    for t in trees:
                        sp = speed(rows, frame, model=m, grid=n, camera=cam, structure=t)
                        if sp is None:
                            continue
                        ok = ok and sp[0] >= need
                        parts.append(f"{m} {cam} {label(t)} {f(sp[0])}x ({f(sp[1])} vs {f(sp[2])} ms)"
                                     f"{_spread(sp[3])}")
            if parts:
                page.targets.append((f"a {TARGET_NAMES[frame]} at least {need:g}x Embree doing "
                                     f"the same work ({n}^3, {size}, {', '.join(models)}, both cameras, "
                                     f"{', '.join(label(t) for t in trees)})", ok, "; ".join(parts)))
    ratios = {fr: [sp[0] for m in models for n in grids for cam in ("framing", "path") for t in trees
                   if (sp := speed(rows, fr, model=m, grid=n, camera=cam, structure=t))] for fr in FRAMES}
    if all(ratios.values()):
        page.shows.append("Secondary rays against Embree (its casts only, same work): " + "; ".join(
            f"{FRAME_TITLES[fr]} {f(min(ratios[fr]))}-{f(max(ratios[fr]))}x" for fr in FRAMES)
            + " over the models, grids, cameras and trees (point-light shadows have no target).")
