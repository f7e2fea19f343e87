"""Side by side: AO frames and AO rays alone with engine.window (SECONDARY_SPEEDUPS["ao_window"]) on
and off (issue 27, brief hC). Wall and process CPU time, median of ROUNDS after a warm-up, interleaved.
python -m bench.ao_window_measure [grids...]"""
import sys, time, gc
import numpy as np
import engine
from engine import effects
from engine.window import cast_window_rays
from bench.common import load_models, path_poses, pose_camera
from bench.exp_secondary import scenes, point_light, recorded_casts

ROUNDS = 5


def timed(fn):
    w = time.perf_counter(); c = time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def main():
    grids = [int(a) for a in sys.argv[1:] if a.isdigit()] or [256, 512]
    models = [a for a in sys.argv[1:] if not a.isdigit()] or ["bunny", "menger"]
    w, h = 640, 480
    for model in load_models(models):
        sc = scenes(point_light(model.mesh), 16)["ao"]
        for n in grids:
            grid = engine.voxelize(model.mesh, n)
            cams = [("framing", engine.Camera.framing(model.mesh.bounds, w, h)),
                    ("path0", pose_camera(grid, path_poses(model.path_file, 1)[0], w, h))]
            for name in ("octree", "k3tree"):
                s = engine.variant(name).build(grid)
                for cname, cam in cams:
                    effects.SECONDARY_SPEEDUPS["ao_window"] = False
                    with recorded_casts() as calls:
                        fr = engine.render(s, cam, "shaded", sc)
                    effects.SECONDARY_SPEEDUPS["ao_window"] = True
                    ao = [c for c in calls if c[0] == "ao"]
                    rays = sum(len(c[2]) for c in ao)
                    def frame(on):
                        effects.SECONDARY_SPEEDUPS["ao_window"] = on
                        try:
                            return engine.render(s, cam, "shaded", sc)
                        finally:
                            effects.SECONDARY_SPEEDUPS["ao_window"] = True
                    a, b = frame(False), frame(True)
                    assert a.rgb.tobytes() == b.rgb.tobytes()
                    def rays_off():
                        for _, o, d, tm, ex in ao:
                            engine.cast_grid(s, o, d, exclusive=ex, tmax=tm, validate=False)
                    def rays_on():
                        for _, o, d, tm, ex in ao:
                            cast_window_rays(s, o, d, ex, tm)
                    res = {k: [] for k in ("frame_off", "frame_on", "rays_off", "rays_on")}
                    fns = {"frame_off": lambda: frame(False), "frame_on": lambda: frame(True),
                           "rays_off": rays_off, "rays_on": rays_on}
                    for f in fns.values():
                        f()
                    for _ in range(ROUNDS):
                        for k, f in fns.items():
                            gc.collect()
                            res[k].append(timed(f))
                    med = {k: (np.median([x[0] for x in v]) * 1e3, np.median([x[1] for x in v]) * 1e3)
                           for k, v in res.items()}
                    print(f"{model.name} {n} {name} {cname} aorays={rays} hits={b.stats.get('rays')} "
                          + " ".join(f"{k}={v[0]:.1f}ms(cpu {v[1]:.1f})" for k, v in med.items())
                          + f" frame x{med['frame_off'][0]/med['frame_on'][0]:.2f} rays x{med['rays_off'][0]/med['rays_on'][0]:.2f}"
                          + f" Mrays/s on {rays/med['rays_on'][0]/1e3:.1f} off {rays/med['rays_off'][0]/1e3:.1f}",
                          flush=True)


if __name__ == "__main__":
    main()
