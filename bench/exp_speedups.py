"""What each speed-up buys: the exact traversal's techniques on and off, against Open3D.

The bunny at the configured grids, 640x480 (and 256x144) frames from the thesis's bunny path
and from ``engine.Camera.framing``. Per tree: ``engine.cast_camera`` without and with the
frame's coarse pass (``coarse=False`` is every ray walked from the grid's entry: the
thesis's jump counts), and a whole shaded frame (``engine.render``, default headlight,
smooth normals: the fused Lambert kernel); the dense array's walk (8^3-cell bricks, no
empty-space skipping); Open3D's RaycastingScene on the original triangles. All on the same
rays, interleaved; Mrays/s count every ray of the frame. The techniques without a switch
(the array's bricks, the trees' leaf bricks, the k = 4 quarter-node skip, the k^3-tree's top
table, the direct unit step, the traces inlined into the cast kernels, 32-bit normals) are
measured against the previous engine in the closing notes of issue 9, not here.
"""
from __future__ import annotations

import gc

import numpy as np

import engine

from .common import (MeshRaycaster, frame_variants, interleaved_rounds, median, open3d_module, path_poses,
                     pose_camera, progress)
from .report import f, label, table

NAME = "speedups"
_QUICK = {"grids": [256, 512], "resolutions": [(640, 480)], "poses": 1, "repeats": 3}
CONFIG = {"quick": _QUICK,
          "full": dict(_QUICK, grids=[256, 512, 1024], resolutions=[(256, 144), (640, 480)], poses=3, repeats=9)}


def _cameras(model, grid, cfg, w, h):
    cams = [("framing", engine.Camera.framing(model.mesh.bounds, w, h))]
    for i, pose in enumerate(path_poses(model.path_file, cfg["poses"])):
        cams.append((f"path {i}", pose_camera(grid, pose, w, h)))
    return cams


def run(cfg, models, log, folders) -> dict:
    model = next(m for m in models if m.name == "bunny")
    peer = MeshRaycaster(model.mesh.triangles) if open3d_module() is not None else None
    rows = []
    bar = progress(total=len(cfg["grids"]) * len(cfg["resolutions"]), desc="speedups")
    for n in cfg["grids"]:
        grid = engine.voxelize(model.mesh, n)
        trees = {v.name: v.build(grid) for v in frame_variants()}
        array = engine.build(grid, "array") if n <= 1024 else None
        for w, h in cfg["resolutions"]:
            for cam_name, cam in _cameras(model, grid, cfg, w, h):
                cont, jumps = {}, {}
                for key, s in trees.items():
                    cont[f"{key}|walk"] = lambda s=s: engine.cast_camera(s, cam, coarse=False)
                    cont[f"{key}|coarse"] = lambda s=s: engine.cast_camera(s, cam)
                    cont[f"{key}|shaded"] = lambda s=s: engine.render(s, cam)
                if array is not None:
                    cont["array|walk"] = lambda: engine.cast_camera(array, cam)
                if peer is not None:
                    o, d = cam.rays()
                    cont["open3d|cast_rays"] = lambda o=o, d=d: peer.cast(o, d)
                res = interleaved_rounds(cont, cfg["repeats"])
                for k, (rounds, last) in res.items():
                    key, what = k.split("|")
                    sec = median(rounds)
                    j = getattr(last, "jumps", None)  # Hits and Frame have them, Open3D's t does not
                    rows.append({"grid": n, "width": w, "height": h, "camera": "framing" if cam_name == "framing"
                                 else "path", "pose": cam_name, "structure": key, "what": what,
                                 "frame_ms": 1e3 * sec, "mrays_s": w * h / sec / 1e6,
                                 "round_ms": [1e3 * x for x in rounds],
                                 "jumps_mean": float(np.mean(j)) if j is not None else None})
            bar.update(1)
        log(f"speedups bunny {n} done")
        del trees, array, grid
        gc.collect()
    bar.close()
    return {"rows": rows, "peer": peer.backend if peer is not None else None}


def _mean(rows, **sel):
    xs = [r["mrays_s"] for r in rows if all(r[k] == v for k, v in sel.items())]
    return float(np.mean(xs)) if xs else None


def _round_ratios(rows, top: dict, bottom: dict, **sel):
    """Per round, the mean Mrays/s of the rows ``top`` selects over that of the rows
    ``bottom`` selects (both within ``sel``), from that round's times: the contenders of a
    frame ran side by side in each round, so the spread over rounds is the noise of the
    ratio itself. [] without per-round times (results saved before they were kept)."""
    def per_round(extra):
        picked = [r for r in rows if all(r.get(k) == v for k, v in dict(sel, **extra).items())]
        if not picked or any(not r.get("round_ms") for r in picked):
            return None
        return np.mean([[r["width"] * r["height"] / (ms / 1e3) / 1e6 for ms in r["round_ms"]] for r in picked], axis=0)
    a, b = per_round(top), per_round(bottom)
    if a is None or b is None or len(a) != len(b):
        return []
    return list(a / b)


def _spread(ratios) -> str:
    """' (rounds lo-hi)' of paired per-round ratios, '' when there are none."""
    return f" (rounds {f(min(ratios))}-{f(max(ratios))})" if ratios else ""


def report(page, saved) -> None:
    if not (saved and saved.get("rows")):
        return
    rows = saved["rows"]
    grids = sorted({r["grid"] for r in rows})
    resolutions = sorted({(r["width"], r["height"]) for r in rows})
    trees = list(dict.fromkeys(r["structure"] for r in rows if r["structure"] not in ("array", "open3d")))
    page.add("## What each speed-up buys: the coarse pass, fused shading, and Open3D beside them")
    page.add(f"Bunny, {', '.join(f'{w}x{h}' for w, h in resolutions)}, the framing camera and the thesis's "
             "bunny path (mean over the poses). `walk`: `engine.cast_camera(coarse=False)`, every ray "
             "walked from the grid's entry (the thesis's jump counts); `coarse`: with the frame's coarse pass "
             "(per 4x4 tile a start and an end distance from the projected occupied 128^3 blocks, empty tiles "
             "culled, then each ray skipped on to its first occupied block of a two-level grid of bits: the same "
             "t, voxel and face for every ray); `shaded`: a whole default frame "
             "(`engine.render`). Mrays/s (jumps per ray). Peer: "
             f"{saved.get('peer') or 'not available'} on the same rays. In the targets drawn from this "
             "table, `(rounds lo-hi)` beside a ratio of medians is the range over the rounds of the same "
             "ratio taken within each round (its contenders ran side by side in every round): the noise "
             "of the ratio itself on this shared machine.")
    head = ["grid", "rays", "camera"] + [f"{label(t)} {w}" for t in trees for w in ("walk", "coarse", "shaded")] + \
           ["array", "Open3D"]
    tab = []
    for n in grids:
        for w, h in resolutions:
            for cam in ("framing", "path"):
                line = [f"{n}^3", f"{w}x{h}", cam]
                for t in trees:
                    for what in ("walk", "coarse", "shaded"):
                        sel = [r for r in rows if (r["grid"], r["width"], r["camera"], r["structure"], r["what"])
                               == (n, w, cam, t, what)]
                        if not sel:
                            line.append("")
                            continue
                        m = np.mean([r["mrays_s"] for r in sel])
                        js = [r["jumps_mean"] for r in sel if r["jumps_mean"] is not None]
                        line.append(f"{f(m)} ({f(np.mean(js), 1)})" if js and what != "shaded" else f(m))
                line.append(f(_mean(rows, grid=n, width=w, camera=cam, structure="array", what="walk")))
                line.append(f(_mean(rows, grid=n, width=w, camera=cam, structure="open3d", what="cast_rays")))
                tab.append(line)
    page.add(table(head, tab))
    big = max(resolutions)
    for n in grids:
        peer = {cam: _mean(rows, grid=n, width=big[0], camera=cam, structure="open3d", what="cast_rays")
                for cam in ("framing", "path")}
        if peer["framing"] is None:
            continue
        for t in ("octree", "k3tree"):
            ratios = {cam: (_mean(rows, grid=n, width=big[0], camera=cam, structure=t, what="coarse") or 0) / peer[cam]
                      for cam in peer}
            rounds = {cam: _round_ratios(rows, dict(structure=t, what="coarse"),
                                         dict(structure="open3d", what="cast_rays"), grid=n, width=big[0], camera=cam)
                      for cam in peer}
            if n >= 512:
                page.targets.append((f"{label(t)} at least 1.0x Open3D on the same rays, bunny {n}^3, "
                                     f"{big[0]}x{big[1]}, both cameras", all(r >= 1.0 for r in ratios.values()),
                                     ", ".join(f"{cam} {f(r)}x{_spread(rounds[cam])}" for cam, r in ratios.items())))
    for n in grids:
        k2 = _mean(rows, grid=n, width=big[0], structure="k3tree", what="coarse")
        k4 = _mean(rows, grid=n, width=big[0], structure="k3tree-k4", what="coarse")
        oc = _mean(rows, grid=n, width=big[0], structure="octree", what="coarse")
        if k2 and k4 and oc:
            k4_rounds = _round_ratios(rows, dict(structure="k3tree-k4"), dict(structure="k3tree"),
                                      grid=n, width=big[0], what="coarse")
            page.targets.append((f"k3tree k=4 no slower than k=2 (coarse frames, bunny {n}^3)", k4 >= k2,
                                 f"k=4/k=2 {f(k4 / k2)}{_spread(k4_rounds)}; k3tree/octree {f(k2 / oc)}"))
        shaded = [(_mean(rows, grid=n, width=big[0], structure=t, what="shaded") or 0) /
                  (_mean(rows, grid=n, width=big[0], structure=t, what="coarse") or 1) for t in trees]
        shaded_rounds = [_round_ratios(rows, dict(what="shaded"), dict(what="coarse"), grid=n, width=big[0],
                                       structure=t) for t in trees]
        page.targets.append((f"a whole shaded frame at >= 0.85 of the traversal's rate (bunny {n}^3)",
                             # three decimals: a ratio that prints as 0.85 may be just under the target
                             min(shaded) >= 0.85, ", ".join(f"{label(t)} {f(s, 3)}{_spread(sr)}"
                                                            for t, s, sr in zip(trees, shaded, shaded_rounds))))
        arr = _mean(rows, grid=n, width=big[0], structure="array", what="walk")
        need = {512: 2.0, 1024: 1.0}.get(n)
        if arr is not None and need:
            page.targets.append((f"dense array (8^3 bricks) >= {need:g} Mrays/s at {n}^3", arr >= need,
                                 f"{f(arr)} Mrays/s"))
    page.shows.append("Coarse pass: " + "; ".join(
        f"{n}^3 {label(t)} {f((_mean(rows, grid=n, width=big[0], structure=t, what='coarse') or 0) / (_mean(rows, grid=n, width=big[0], structure=t, what='walk') or 1))}x"
        for n in grids for t in ("octree", "k3tree")) + " the walk's rate on the same frames.")
