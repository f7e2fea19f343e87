"""Effect cost (issue 5): frame time per effect set, as a ratio to the primary-only frame.

The bunny at the configured grids, each tree structure, 640x480, the thesis's bunny camera
poses. Every effect set of one structure and grid is rendered interleaved with the others
(warm-up, then the median of the repeats), so each ratio compares frames of the same run.
Rows: ``engine.cast_camera`` of the same primary rays with the same coarse pass (no frame at
all), then primary only (flat albedo, no light), + lambert (faceted normals), + smooth
normals, and on top of that each of + shadows (from offset origins, and from exact faces),
+ AO 4, + AO 16 (offset, exact faces, blurred), + fog, + AA 4 (4 primary rays a pixel).
"""
from __future__ import annotations

import gc
from pathlib import Path

import numpy as np

import engine

from .common import frame_variants, interleaved, path_poses, pose_camera, progress
from .report import label, pyplot, table

NAME = "effects"
_QUICK = {"grids": [256], "resolution": (640, 480), "poses": 1, "repeats": 2,
          "picture_structure": "k3tree"}   # the structure of docs/img/effects.png, at the first grid
CONFIG = {"quick": _QUICK, "full": dict(_QUICK, grids=[256, 512, 1024], poses=2, repeats=3)}
PICTURE = "effects.png"

LIGHT = (-1.0, -2.0, -1.0)


def effect_sets():
    S, L = engine.Scene, engine.Light
    lam = (L(direction=LIGHT, shadows=False),)
    sh = (L(direction=LIGHT, shadows=True),)
    return [
        ("primary only", S(lights=(), ambient=1.0, smooth_normals=False)),
        ("+ lambert", S(lights=lam, smooth_normals=False)),
        ("+ smooth normals", S(lights=lam, smooth_normals=True)),
        ("+ shadows", S(lights=sh, smooth_normals=True)),
        ("+ shadows (exact faces)", S(lights=sh, smooth_normals=True, secondary_origin="face")),
        ("+ AO 4", S(lights=lam, smooth_normals=True, ao_samples=4)),
        ("+ AO 16", S(lights=lam, smooth_normals=True, ao_samples=16)),
        ("+ AO 16 (exact faces)", S(lights=lam, smooth_normals=True, ao_samples=16, secondary_origin="face")),
        ("+ AO 16 blurred", S(lights=lam, smooth_normals=True, ao_samples=16, ao_blur=2)),
        ("+ fog", S(lights=lam, smooth_normals=True, fog=(0.002, (255, 255, 255)))),
        ("+ AA 4", S(lights=lam, smooth_normals=True, samples=4)),
    ]


def run(cfg, models, log, folders) -> dict:
    model = next(m for m in models if m.name == "bunny")
    rows = []
    sets = effect_sets()
    cases = [(n, v) for n in cfg["grids"] for v in frame_variants()]
    bar = progress(total=len(cases), desc="effects")
    w, h = cfg["resolution"]
    grids = {}
    for n, variant in cases:
        if n not in grids:
            grids.clear()
            gc.collect()
            grids[n] = engine.voxelize(model.mesh, n)
        grid = grids[n]
        key = variant.name
        s = variant.build(grid)
        poses = path_poses(model.path_file, cfg["poses"])
        acc = {name: [] for name, _ in sets}
        acc["engine.cast_camera (no frame)"] = []
        rays = {}
        for pose in poses:
            cam = pose_camera(grid, pose, w, h)
            # the same primary rays as the frame, coarse pass included: what a frame adds is its colours
            cont = {"engine.cast_camera (no frame)": lambda cam=cam: engine.cast_camera(s, cam)}
            for name, sc in sets:
                cont[name] = (lambda sc=sc, cam=cam: engine.render(s, cam, mode="shaded", scene=sc))
            res = interleaved(cont, cfg["repeats"])
            for name in acc:
                acc[name].append(res[name][0])
            for name, _ in sets:
                st = res[name][1].stats
                rays[name] = st.get("rays")
                rays[name + ":effects"] = st.get("effects")
        base = float(np.mean(acc["primary only"]))
        for name in acc:
            ft = float(np.mean(acc[name]))
            rows.append({"grid": n, "structure": key, "effects": name, "frame_ms": 1e3 * ft,
                         "ratio_to_primary": ft / base,
                         "rays": rays.get(name), "effects_run": rays.get(name + ":effects")})
        if n == cfg["grids"][0] and key == cfg["picture_structure"]:
            _pictures(s, cam, sets, folders.img)
        log(f"effects {n} {key} done")
        del s
        bar.update(1)
    bar.close()
    return {"rows": rows}


def _pictures(s, cam, sets, img: Path):
    """The same view with each effect set, side by side (docs/img/effects.png)."""
    plt = pyplot()
    pick = [x for x in sets if x[0] in ("primary only", "+ lambert", "+ smooth normals", "+ shadows", "+ AO 16", "+ fog")]
    fig, axes = plt.subplots(1, len(pick), figsize=(2.6 * len(pick), 2.3))
    for ax, (name, sc) in zip(axes, pick):
        ax.imshow(engine.render(s, cam, mode="shaded", scene=sc).rgb)
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    img.mkdir(parents=True, exist_ok=True)
    fig.savefig(img / PICTURE, dpi=110)
    plt.close(fig)


def report(page, saved) -> None:
    page.add("## 5. Effect cost (issue 5)")
    if not (saved and saved.get("rows")):
        page.add("Not measured in this run: the effects experiment did not run.")
        return
    rows = saved["rows"]
    page.add("The bunny, 640x480, the thesis's bunny camera, `engine.render(mode='shaded', scene=...)`; "
             "every effect set of one structure and grid interleaved in the same loop; ratio to the "
             "primary-only frame (flat albedo, no light) of the same run. `+ shadows`, `+ AO`, `+ fog` each "
             "add one effect to lambert + smooth normals.")
    sets = list(dict.fromkeys(r["effects"] for r in rows))
    cols = list(dict.fromkeys((r["grid"], r["structure"]) for r in rows))
    idx = {(r["grid"], r["structure"], r["effects"]): r for r in rows}
    tab = []
    for s in sets:
        line = [s]
        for c in cols:
            r = idx.get((c[0], c[1], s))
            line.append(f"{r['frame_ms']:.0f} ms / {r['ratio_to_primary']:.2f}" if r else "-")
        tab.append(line)
    page.add(table(["effects"] + [f"{g}^3 {label(k)}" for g, k in cols], tab))
    off = [(c, idx.get((c[0], c[1], "primary only")), idx.get((c[0], c[1], "engine.cast_camera (no frame)"))) for c in cols]
    off = [(c, a["frame_ms"] / b["frame_ms"]) for c, a, b in off if a and b]
    if off:
        mean_off = float(np.mean([x for _, x in off]))
        page.targets.append(("effects that are off cost under 3 % (primary-only frame / bare engine.cast_camera of the "
                             "same rays, mean over the cases; single cases carry the machine's noise)",
                             mean_off < 1.03, f"mean {mean_off:.3f}; " + ", ".join(f"{g}^3 {label(k)} {x:.2f}" for (g, k), x in off)))
        r = idx.get((512, "k3tree", "primary only"))
        if r:
            page.shows.append(f"A whole primary-only 640x480 frame of the bunny at 512 through the k3tree "
                              f"(engine.render) takes {r['frame_ms']:.0f} ms, {0.3072 / (r['frame_ms'] / 1e3):.2f} Mrays/s.")
    for name in ("+ shadows", "+ AO 4", "+ AO 16", "+ fog"):
        xs = [idx[(c[0], c[1], name)]["ratio_to_primary"] for c in cols if (c[0], c[1], name) in idx]
        if xs:
            page.shows.append(f"Effect cost: {name} makes a frame {min(xs):.2f}-{max(xs):.2f}x the primary-only frame.")
    if (page.folders.img / PICTURE).exists():
        page.add("![effects](img/effects.png)")
    rays = [(r["effects"], r.get("rays"), r.get("effects_run")) for r in rows if r["grid"] == cols[0][0] and r["structure"] == cols[0][1]]
    page.add("Rays cast by kind and the effects that ran (first column's case): " +
             "; ".join(f"{e}: {ry} {er}" for e, ry, er in rays if ry is not None) + ".")
