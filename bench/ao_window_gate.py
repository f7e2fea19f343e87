"""Where the AO windows pay (issue 27, engine.window.windows_pay): per model, grid, camera and tree,
the AO frame with the windows forced on (every block, whatever its rays) against off, CPU and wall
time, interleaved, with the rays a block, the grid's fill units (1 + voxels / n^2) and what the gate
decides. ``--contour``: contour frames (grids voxelized with contours) with the windows on against
off instead, the gate left as it is. Median of ROUNDS rounds after a warm-up; the bytes are checked
equal. python -m bench.ao_window_gate [--contour] [model:grid ...] (default bunny:512 menger:512)"""
import sys
import time

import numpy as np

import engine
from engine import effects, window
from bench.common import host_probe, load_models, path_poses, pose_camera
from bench.exp_secondary import point_light, scenes

ROUNDS = 7
FORCED = 0            # MIN_RAYS_PER_BLOCK: every block takes a window
OFF = float("inf")    # no block does


def _rays_a_block(s, cam, scene, surface):
    """(AO rays, blocks) the gate weighs in the frame's largest ``ao_occlusion`` call (what it
    asks ``windows_pay``)."""
    seen = []
    real = window.windows_pay

    def spy(st, rays, blocks, min_rays=None):
        seen.append((rays, blocks))
        return real(st, rays, blocks, min_rays)

    window.windows_pay = spy
    try:
        engine.render(s, cam, "shaded", scene, surface=surface)
    finally:
        window.windows_pay = real
    return max(seen) if seen else (0, 0)


def _frame(s, cam, scene, surface, min_rays=None, on=True):
    def run():
        kept = window.MIN_RAYS_PER_BLOCK
        if min_rays is not None:
            window.MIN_RAYS_PER_BLOCK = min_rays
        effects.SECONDARY_SPEEDUPS["ao_window"] = on
        try:
            return engine.render(s, cam, "shaded", scene, surface=surface)
        finally:
            window.MIN_RAYS_PER_BLOCK = kept
            effects.SECONDARY_SPEEDUPS["ao_window"] = True
    return run


def main():
    contour = "--contour" in sys.argv
    specs = [a for a in sys.argv[1:] if not a.startswith("--")] or ["bunny:512", "menger:512"]
    surface = "contour" if contour else "voxel"
    print(f"host probe {host_probe():.1f} ms; {'contour frames, windows on / off' if contour else 'windows forced / off'}")
    for spec in specs:
        name, n = spec.split(":")
        model = load_models([name])[0]
        grid = engine.voxelize(model.mesh, int(n), contours=contour)
        scene = scenes(point_light(model.mesh), 16)["ao"]
        cams = [("framing", engine.Camera.framing(model.mesh.bounds, 640, 480)),
                ("path0", pose_camera(grid, path_poses(model.path_file, 1)[0], 640, 480))]
        for kind in ("octree", "k3tree"):
            s = engine.build(grid, kind)
            units = window.fill_units(s)
            for cname, cam in cams:
                if contour:
                    fast, slow = _frame(s, cam, scene, surface), _frame(s, cam, scene, surface, on=False)
                else:
                    fast, slow = _frame(s, cam, scene, surface, FORCED), _frame(s, cam, scene, surface, OFF)
                assert fast().rgb.tobytes() == slow().rgb.tobytes()
                wall, cpu = {0: [], 1: []}, {0: [], 1: []}
                for _ in range(ROUNDS):
                    for i, fn in enumerate((fast, slow)):
                        w, c = time.perf_counter(), time.process_time()
                        fn()
                        wall[i].append(time.perf_counter() - w)
                        cpu[i].append(time.process_time() - c)
                ratio = {k: float(np.median(np.array(v[1]) / np.array(v[0]))) for k, v in (("wall", wall), ("cpu", cpu))}
                rays, blocks = _rays_a_block(s, cam, scene, surface)
                per = rays / blocks if blocks else 0.0
                gate = window.windows_pay(s, rays, blocks) if blocks else False
                print(f"{spec} {kind} {cname}: off / {'on' if contour else 'forced'} CPU {ratio['cpu']:.2f}x, "
                      f"wall {ratio['wall']:.2f}x ({1e3 * np.median(wall[0]):.1f} / {1e3 * np.median(wall[1]):.1f} ms); "
                      f"{per:.0f} rays a block, {units:.1f} fill units, {per / units:.0f} a unit: "
                      f"the gate {'takes the windows' if gate else 'leaves them'}", flush=True)


if __name__ == "__main__":
    main()
