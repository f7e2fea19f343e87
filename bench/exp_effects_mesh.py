"""Effects vs the mesh (issue 13): shadows, AO and anti-aliased edges of the voxel frames
against the same pixels of the original triangles, for both secondary-ray origins, on both
surfaces (issue 28: ``surface="contour"``, whose secondary rays leave from the contour hit).

Ground truth: ``common.MeshRaycaster`` on the original triangles (Open3D's RaycastingScene,
else trimesh's Embree intersector). Per model, one camera (``Camera.framing``) and a sun; per
grid and origin (``secondary_origin`` "face": the exact voxel answer, "offset": the
default):

- **shadows**: a pixel's shadow bit is, for the voxels, "lit without shadows, black with
  them" (ambient 0), and for the mesh, "its triangle faces the sun and a ray from just off
  it towards the sun hits a triangle". Compared over the pixels both hit and both light:
  the share that disagree, split into voxel-dark/mesh-lit (acne, and shadow edges shifted
  by the voxel geometry) and voxel-lit/mesh-dark (leaks, and the same edges);
- **AO**: occlusion (AO alone, ambient 1: occlusion = 1 - grey/255) within the same world
  radius at every grid (8 voxels at 256), the mesh's from ``mesh_ao_samples`` stratified
  cosine-weighted rays about the hit triangle's normal; mean absolute error and mean signed
  error (bias) over the pixels both hit, at ``ao_samples`` rays and at ``mesh_ao_samples``;
- **time**: frame time (warm-up, then the median of ``repeats`` interleaved rounds) of the
  lit frame without shadows, with shadows, and of the AO frame, per origin and surface (one
  grid voxelized with contours serves both: its voxel frames are those of a grid without);
- **anti-aliasing**: coverage per pixel (unlit white on black) at ``aa_samples`` samples
  against the mesh silhouette's area (``coverage_grid``^2 sub-pixel rays on the mesh),
  mean absolute error over the mesh's edge pixels (area strictly between 0 and 1); the
  same against the voxels' own silhouette area (the same sub-pixel rays cast through the
  structure), which isolates the sampling error from the voxelization's (a conservative
  voxelization grows the silhouette by up to a voxel); and the frame time.

``run(cfg, models, log, folders)`` returns {"rows", "aa_rows", "backend", "config"};
``report(results)`` turns that payload into the study's markdown section.
"""
from __future__ import annotations

import gc
import math
import time

import numpy as np

import engine

from .common import MeshRaycaster, interleaved

NAME = "effects_mesh"
TITLE = "Effects vs the mesh"
CONFIG = {
    "quick": {"models": ["bunny", "menger"], "grids": [128, 256, 512], "resolution": (320, 240),
              "repeats": 3, "ao_samples": 16, "mesh_ao_samples": 64, "aa_samples": [1, 4, 16],
              "coverage_grid": 8, "structure": "k3tree", "max_grid": {}},
    # the sponge is all surface: 6.5 M voxels at 512, four times that at 1024, so it stops at 512
    "full": {"models": ["bunny", "teapot", "menger"], "grids": [128, 256, 512, 1024],
             "resolution": (640, 480), "repeats": 5, "ao_samples": 16, "mesh_ao_samples": 256,
             "aa_samples": [1, 4, 16], "coverage_grid": 8, "structure": "k3tree", "max_grid": {"menger": 512}},
}
ORIGINS = ("face", "offset")
SURFACES = ("voxel", "contour")
SUN = (-0.6, -1.0, -0.5)
AO_RADIUS_AT_256 = 8.0  # voxels at grid 256; the same world radius at every grid
VIEW = {"menger": (1.0, 0.8, 1.4)}  # the camera's direction per model, else the README's bunny view
DEFAULT_VIEW = (0.2, 0.35, 1.0)


# ---------------------------------------------------------------- the mesh's answers

class MeshTruth:
    """First hits (t, unit normal facing the ray) and occlusion tests on the original triangles."""

    def __init__(self, triangles: np.ndarray):
        e1 = triangles[:, 1] - triangles[:, 0]
        e2 = triangles[:, 2] - triangles[:, 0]
        n = np.cross(e1, e2)
        self.normals = n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
        self.caster = MeshRaycaster(triangles)
        self.backend = self.caster.backend

    def first_hits(self, o, d):
        t, tri = self.caster.hits(o, d)
        n = np.zeros((len(t), 3))
        hit = tri >= 0
        n[hit] = self.normals[tri[hit]]
        n[np.einsum("ij,ij->i", n, d) > 0] *= -1.0  # two-sided, as the engine lights
        return t, n

    def blocked(self, o, d, tmax=np.inf):
        t = self.caster.cast(np.ascontiguousarray(o), np.ascontiguousarray(d))
        return t < tmax


def cosine_directions(normals, k, seed):
    """k stratified cosine-weighted directions about each normal (rank-1 lattice, one random
    shift per row: the engine's sampling, with NumPy's generator)."""
    rng = np.random.default_rng(seed)
    shift = rng.random((len(normals), 2))
    j = np.arange(k)
    u1 = ((j[None, :] + 0.5) / k + shift[:, :1]) % 1.0
    u2 = (j[None, :] * 0.6180339887498949 + shift[:, 1:]) % 1.0
    r, phi = np.sqrt(u1), 2.0 * np.pi * u2
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(normals, t1)
    d = ((r * np.cos(phi))[..., None] * t1[:, None] + (r * np.sin(phi))[..., None] * t2[:, None]
         + np.sqrt(1.0 - u1)[..., None] * normals[:, None])
    return d.reshape(-1, 3)


def coverage(first_t, cam, m):
    """Share of an m x m grid of sub-pixel rays per pixel that hit, (h, w); ``first_t(o, d)``
    gives the first-hit t of world rays (unit directions), inf on a miss."""
    tan_v = math.tan(math.radians(cam.fov) / 2)
    tan_h = tan_v * cam.width / cam.height
    cols, rows = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    cov = np.zeros((cam.height, cam.width))
    for sy in (np.arange(m) + 0.5) / m:
        for sx in (np.arange(m) + 0.5) / m:
            x = (2.0 * (cols + sx) / cam.width - 1.0) * tan_h
            y = (1.0 - 2.0 * (rows + sy) / cam.height) * tan_v
            d = (cam.forward + x[..., None] * cam.right + y[..., None] * cam.true_up).reshape(-1, 3)
            d /= np.linalg.norm(d, axis=1)[:, None]
            o = np.broadcast_to(cam.eye, d.shape)
            cov += np.isfinite(first_t(np.ascontiguousarray(o), d)).reshape(cov.shape)
    return cov / (m * m)


# ---------------------------------------------------------------- the experiment

def _scenes(origin, radius, ao_samples):
    white = (255, 255, 255)
    sun = engine.Light(direction=SUN, shadows=True)
    return {
        "shadows": engine.Scene(lights=(sun,), ambient=0.0, color=white, secondary_origin=origin),
        "ao": engine.Scene(lights=(), ambient=1.0, color=white, ao_samples=ao_samples, ao_radius=radius,
                           secondary_origin=origin),
    }


def run(cfg, models, log, folders) -> dict:
    w, h = cfg["resolution"]
    toward = -np.asarray(SUN) / np.linalg.norm(SUN)
    rows, aa_rows = [], []
    backend = None
    for model in [m for m in models if m.name in cfg["models"]]:
        mesh = model.mesh
        truth = MeshTruth(mesh.triangles)
        backend = truth.backend
        cam = engine.Camera.framing(mesh.bounds, w, h, fov=40, direction=VIEW.get(model.name, DEFAULT_VIEW))
        o, d = cam.rays()
        t_m, n_m = truth.first_hits(o, d)
        hit_m = np.isfinite(t_m)
        eps = 1e-4 * float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
        p_m = o + np.where(hit_m, t_m, 0.0)[:, None] * d + eps * n_m
        lam_m = n_m @ toward
        faces_sun = hit_m & (lam_m > 0)
        shadow_m = np.zeros(len(t_m), bool)
        shadow_m[faces_sun] = truth.blocked(p_m[faces_sun], np.broadcast_to(toward, (faces_sun.sum(), 3)))
        cov_m = coverage(truth.caster.cast, cam, cfg["coverage_grid"])
        edge = (cov_m > 0) & (cov_m < 1)
        occ_m = None
        for n in [g for g in cfg["grids"] if g <= cfg["max_grid"].get(model.name, g)]:
            gc.collect()
            t0 = time.perf_counter()
            grid = engine.voxelize(mesh, n, contours=True)
            s = engine.variant(cfg["structure"]).build(grid)
            prep = time.perf_counter() - t0
            radius = AO_RADIUS_AT_256 * n / 256
            if occ_m is None:  # the mesh's AO at that world radius, once per model
                k = cfg["mesh_ao_samples"]
                rows_m = np.flatnonzero(hit_m)
                dirs = cosine_directions(n_m[rows_m], k, seed=1)
                occ_m = np.full(len(t_m), np.nan)
                occ_m[rows_m] = truth.blocked(np.repeat(p_m[rows_m], k, axis=0), dirs,
                                              radius * grid.voxel_size).reshape(-1, k).mean(axis=1)
            lit_scene = engine.Scene(lights=(engine.Light(direction=SUN),), ambient=0.0, color=(255, 255, 255))
            contenders = {}
            for surface in SURFACES:
                contenders[f"lit:{surface}"] = lambda surface=surface: engine.render(s, cam, "shaded", lit_scene,
                                                                                     surface=surface)
                for origin in ORIGINS:
                    for what, sc in _scenes(origin, radius, cfg["ao_samples"]).items():
                        contenders[f"{what}:{origin}:{surface}"] = (
                            lambda sc=sc, surface=surface: engine.render(s, cam, "shaded", sc, surface=surface))
            for k in cfg["aa_samples"]:
                sc = engine.Scene(lights=(), ambient=1.0, color=(255, 255, 255), background=(0, 0, 0), samples=k)
                contenders[f"aa:{k}"] = lambda sc=sc: engine.render(s, cam, "shaded", sc)
            res = interleaved(contenders, cfg["repeats"])
            for surface, origin in ((surface, origin) for surface in SURFACES for origin in ORIGINS):
                lit = res[f"lit:{surface}"][1]
                lit0 = lit.rgb.reshape(-1, 3)[:, 0] > 0
                hit_v = np.isfinite(lit.depth.reshape(-1))
                both = hit_v & faces_sun & lit0
                sh = res[f"shadows:{origin}:{surface}"][1]
                shadow_v = lit0 & (sh.rgb.reshape(-1, 3)[:, 0] == 0)
                ao = res[f"ao:{origin}:{surface}"][1]
                occ_v = 1.0 - ao.rgb.reshape(-1, 3)[:, 0] / 255.0
                ref = engine.render(s, cam, "shaded", _scenes(origin, radius, cfg["mesh_ao_samples"])["ao"],
                                    surface=surface)
                occ_ref = 1.0 - ref.rgb.reshape(-1, 3)[:, 0] / 255.0
                ao_px = hit_v & hit_m
                rows.append({
                    "model": model.name, "grid": n, "surface": surface, "origin": origin, "voxels": len(grid),
                    "pixels_compared": int(both.sum()),
                    "shadow_disagree": float((shadow_v[both] != shadow_m[both]).mean()),
                    "voxel_dark_mesh_lit": float((shadow_v & ~shadow_m)[both].mean()),
                    "voxel_lit_mesh_dark": float((~shadow_v & shadow_m)[both].mean()),
                    "ao_error": float(np.abs(occ_v - occ_m)[ao_px].mean()),
                    "ao_bias": float((occ_v - occ_m)[ao_px].mean()),
                    "ao_error_converged": float(np.abs(occ_ref - occ_m)[ao_px].mean()),
                    "lit_ms": 1e3 * res[f"lit:{surface}"][0],
                    "shadow_ms": 1e3 * res[f"shadows:{origin}:{surface}"][0],
                    "ao_ms": 1e3 * res[f"ao:{origin}:{surface}"][0],
                    "shadow_rays": sh.stats["rays"], "ao_rays": ao.stats["rays"],
                    "prepare_seconds": prep,
                })
            base_ms = res["aa:1"][0]
            cov_v = coverage(lambda o, d: engine.cast(s, o, d).t, cam, cfg["coverage_grid"])
            edge_v = (cov_v > 0) & (cov_v < 1)
            for k in cfg["aa_samples"]:
                f = res[f"aa:{k}"][1]
                cov = f.rgb[..., 0] / 255.0
                aa_rows.append({"model": model.name, "grid": n, "samples": k, "edge_pixels": int(edge.sum()),
                                "edge_error": float(np.abs(cov - cov_m)[edge].mean()),
                                "voxel_edge_pixels": int(edge_v.sum()),
                                "voxel_edge_error": float(np.abs(cov - cov_v)[edge_v].mean()),
                                "frame_ms": 1e3 * res[f"aa:{k}"][0], "ratio_to_1": res[f"aa:{k}"][0] / base_ms,
                                "primary_rays": f.stats["rays"]["primary"]})
            log(f"effects vs mesh: {model.name} {n} done")
            del s, grid, res, contenders
    return {"rows": rows, "aa_rows": aa_rows, "backend": backend,
            "config": {k: cfg[k] for k in ("grids", "resolution", "repeats", "ao_samples", "mesh_ao_samples",
                                           "aa_samples", "coverage_grid", "structure", "max_grid")}}


# ---------------------------------------------------------------- the report section

def _pct(x):
    return f"{100 * x:.2f}"


def report(page, saved) -> None:
    """The study's section from ``run``'s saved payload."""
    page.body.append(_section(saved))


def _section(results) -> str:
    out = [f"## {TITLE}", ""]
    if not results or not results.get("rows"):
        return "\n".join(out + [f"Not run{': ' + results['skipped'] if results and results.get('skipped') else ''}.", ""])
    cfg = results["config"]
    w, h = cfg["resolution"]
    out += [
        f"The same pixels rendered from the voxels and cast on the original triangles "
        f"({results['backend']}), {w}x{h}, {cfg['structure']}, sun {SUN}. `face`: secondary rays "
        "leave the hit voxel's entry face (the exact voxel answer); `offset` (the default): they "
        "leave 1 voxel off it along the bisector of the smooth and face normals, probed "
        "(engine/effects.py). Surface `contour` (issue 28): the frame's hits and its secondary "
        "rays' occluders are the voxels' contours (box ∩ slab), and a hit on a slab's plane "
        "launches its rays from that point itself, its plane's normal the face's (so the lift is "
        "1 voxel along the smooth normal). Shadow columns: share of the pixels both hit and both light whose "
        "shadow differs from the mesh's, and its two sides. AO: occlusion within "
        f"{AO_RADIUS_AT_256:g} voxels at 256 (the same world radius at every grid), mean absolute "
        f"error against the mesh's ({cfg['mesh_ao_samples']} rays a pixel) at {cfg['ao_samples']} "
        f"rays a pixel (signed mean in brackets) and at {cfg['mesh_ao_samples']}. Times: median "
        f"frame of {cfg['repeats']} interleaved rounds after a warm-up; x: over the lit frame "
        "without shadows.",
        "",
        "| model | grid | surface | origin | shadow differs % | dark, mesh lit % | lit, mesh dark % | "
        f"AO error {cfg['ao_samples']} (bias) | AO error {cfg['mesh_ao_samples']} | shadow frame ms (x) | "
        f"AO {cfg['ao_samples']} frame ms (x) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        out.append(
            f"| {r['model']} | {r['grid']} | {r.get('surface', 'voxel')} | {r['origin']} | {_pct(r['shadow_disagree'])} | "
            f"{_pct(r['voxel_dark_mesh_lit'])} | {_pct(r['voxel_lit_mesh_dark'])} | "
            f"{r['ao_error']:.3f} ({r['ao_bias']:+.3f}) | {r['ao_error_converged']:.3f} | "
            f"{r['shadow_ms']:.0f} ({r['shadow_ms'] / r['lit_ms']:.2f}) | "
            f"{r['ao_ms']:.0f} ({r['ao_ms'] / r['lit_ms']:.2f}) |")
    out += ["", _findings(results["rows"]), ""]
    if results.get("aa_rows"):
        out += [
            f"Anti-aliasing: the frame's coverage per pixel (unlit white on black) against the "
            f"silhouette's area ({cfg['coverage_grid']}x{cfg['coverage_grid']} sub-pixel rays), mean "
            "absolute error over the edge pixels (area strictly between 0 and 1): of the mesh's "
            "silhouette (sampling and voxelization together), and of the voxels' own (sampling "
            "alone). Frame time and its ratio to one sample a pixel.",
            "",
            "| model | grid | samples | error vs mesh edge | error vs voxel edge | frame ms (x) |",
            "|---|---|---|---|---|---|",
        ]
        for r in results["aa_rows"]:
            out.append(f"| {r['model']} | {r['grid']} | {r['samples']} | {r['edge_error']:.3f} "
                       f"({r['edge_pixels']:,} px) | {r['voxel_edge_error']:.3f} ({r['voxel_edge_pixels']:,} px) | "
                       f"{r['frame_ms']:.0f} ({r['ratio_to_1']:.2f}) |")
        out.append("")
    return "\n".join(out)


def _findings(rows) -> str:
    """One paragraph from the numbers: how far each origin is from the mesh, and what it costs;
    then the contours' offset rows against the voxels' (rows saved before issue 28 are voxel rows)."""
    by = {(r["model"], r["grid"], r["origin"]): r for r in rows if r.get("surface", "voxel") == "voxel"}
    parts = []
    for model in dict.fromkeys(r["model"] for r in rows):
        grids = sorted({r["grid"] for r in rows if r["model"] == model})
        pairs = [(by[(model, n, "face")], by[(model, n, "offset")]) for n in grids
                 if (model, n, "face") in by and (model, n, "offset") in by]
        if not pairs:
            continue
        acne = ", ".join(f"{_pct(f['voxel_dark_mesh_lit'])} -> {_pct(o['voxel_dark_mesh_lit'])} % at {f['grid']}"
                         for f, o in pairs)
        ao = ", ".join(f"{f['ao_error_converged']:.3f} -> {o['ao_error_converged']:.3f}" for f, o in pairs)
        cost = max(o["shadow_ms"] / f["shadow_ms"] for f, o in pairs)
        parts.append(f"**{model}**: pixels dark where the mesh is lit, face -> offset: {acne}; converged AO "
                     f"error face -> offset: {ao}; the offset shadow frame costs at most {cost:.2f}x the face one")
    text = "What this shows: " + "; ".join(parts) + "."
    contour = {(r["model"], r["grid"]): r for r in rows if r.get("surface") == "contour" and r["origin"] == "offset"}
    pairs = [(by[key + ("offset",)], c) for key, c in contour.items() if key + ("offset",) in by]
    if pairs:
        acne = ", ".join(f"{r['model']} {r['grid']} {_pct(v['voxel_dark_mesh_lit'])} -> {_pct(r['voxel_dark_mesh_lit'])}"
                         for v, r in pairs)
        ao = ", ".join(f"{v['ao_error_converged']:.3f} -> {r['ao_error_converged']:.3f}" for v, r in pairs)
        worst = max(r["voxel_dark_mesh_lit"] for _, r in pairs)
        better = sum(r["ao_error_converged"] <= v["ao_error_converged"] for v, r in pairs)
        cost = max(r["shadow_ms"] / v["shadow_ms"] for v, r in pairs)
        text += (f" With contours (offset, the default), pixels dark where the mesh is lit, voxels -> contours: "
                 f"{acne} % (at most {_pct(worst)} %, issue 28's target 0.20 %); converged AO error: {ao} "
                 f"(as good or better in {better} of {len(pairs)}); the contour shadow frame costs at most "
                 f"{cost:.2f}x the voxel one.")
    return text
