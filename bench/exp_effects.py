"""Effect cost (issue 5): frame time per effect set, as a ratio to the primary-only frame.

The bunny at the configured grids, each tree structure, 640x480, the thesis's bunny camera
poses. Every effect set of one structure and grid is rendered interleaved with the others
(warm-up, then the median of the repeats), so each ratio compares frames of the same run.
Rows: ``engine.cast`` of the same primary rays (no frame at all), then primary only (flat
albedo, no light), + lambert (faceted normals), + smooth normals, and on top of that each of
+ shadows, + AO 4, + AO 16, + fog.
"""
from __future__ import annotations

import gc

import numpy as np

import engine

from .common import frame_variants, interleaved, path_poses, pose_camera, progress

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
        ("+ AO 4", S(lights=lam, smooth_normals=True, ao_samples=4)),
        ("+ AO 16", S(lights=lam, smooth_normals=True, ao_samples=16)),
        ("+ fog", S(lights=lam, smooth_normals=True, fog=(0.002, (255, 255, 255)))),
    ]


def run(cfg, models, log) -> dict:
    model = next(m for m in models if m.name == "bunny")
    rows = []
    sets = effect_sets()
    cases = [(n, v) for n in cfg["effect_grids"] for v in frame_variants()]
    bar = progress(total=len(cases), desc="effects")
    w, h = cfg["peer_resolution"]
    grids = {}
    for n, variant in cases:
        if n not in grids:
            grids.clear()
            gc.collect()
            grids[n] = engine.voxelize(model.mesh, n)
        grid = grids[n]
        key = variant.name
        s = variant.build(grid)
        poses = path_poses(model.path_file, cfg["effect_poses"])
        acc = {name: [] for name, _ in sets}
        acc["engine.cast (no frame)"] = []
        rays = {}
        for pose in poses:
            cam = pose_camera(grid, pose, w, h)
            o, d = cam.rays()
            cont = {"engine.cast (no frame)": lambda o=o, d=d: engine.cast(s, o, d)}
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
        if cfg.get("img_dir") and n == cfg["effect_grids"][0] and key == "k3tree":
            _pictures(s, cam, sets, cfg["img_dir"])
        log(f"effects {n} {key} done")
        del s
        bar.update(1)
    bar.close()
    return {"rows": rows}


def _pictures(s, cam, sets, img_dir):
    """The same view with each effect set, side by side (docs/img/effects.png)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path
    pick = [x for x in sets if x[0] in ("primary only", "+ lambert", "+ smooth normals", "+ shadows", "+ AO 16", "+ fog")]
    fig, axes = plt.subplots(1, len(pick), figsize=(2.6 * len(pick), 2.3))
    for ax, (name, sc) in zip(axes, pick):
        ax.imshow(engine.render(s, cam, mode="shaded", scene=sc).rgb)
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    Path(img_dir).mkdir(parents=True, exist_ok=True)
    fig.savefig(Path(img_dir) / "effects.png", dpi=110)
    plt.close(fig)
