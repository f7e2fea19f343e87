"""The study (bench/) cannot rot unseen: its page is what the committed results say, every
experiment has the shape the runner relies on, and one experiment runs end to end."""
import shutil

import numpy as np

from bench import common, exp_thesis, report
from bench.__main__ import save_results
from bench.experiments import EXPERIMENTS

import engine


def _section_through_json(experiment, saved, cfg, folders):
    """(page, results): the experiment's section written from what its runner saved, read back
    through JSON as ``python -m bench --report-only`` reads it; its figures under ``folders.img``."""
    save_results(folders.results, experiment.NAME, dict(saved, config=cfg))
    loaded = report.load(folders.results, experiment.NAME)
    page = report.Page({experiment.NAME: loaded}, {}, folders)
    folders.img.mkdir()
    experiment.report(page, loaded)
    return page, loaded


def test_every_experiment_has_a_name_a_config_for_both_runs_a_run_and_a_report():
    names = [e.NAME for e in EXPERIMENTS]
    assert len(set(names)) == len(names)
    for e in EXPERIMENTS:
        assert set(e.CONFIG) == {"quick", "full"}, e.NAME
        # a key in one run only would be a typo the other run silently ignores
        assert set(e.CONFIG["quick"]) == set(e.CONFIG["full"]), e.NAME
        assert callable(e.run) and callable(e.report), e.NAME


def test_the_study_page_regenerates_from_the_committed_results(tmp_path):
    # the results, and the figures the runs drew (the page links effects.png where it exists)
    for folder in ("results", "img"):
        shutil.copytree(common.ROOT / "docs" / folder, tmp_path / folder)
    report.write(common.Folders(tmp_path), EXPERIMENTS)
    assert (tmp_path / "study.md").read_text() == (common.ROOT / "docs" / "study.md").read_text()


def test_the_thesis_experiment_runs_on_a_tiny_grid_and_writes_its_section(tmp_path):
    cfg = dict(exp_thesis.CONFIG["quick"], grids=[16], resolutions=[(32, 24)], peer_resolution=(32, 24),
               poses=1, repeats=1)
    folders = common.Folders(tmp_path)
    saved = exp_thesis.run(cfg, common.load_models(["bunny"]), lambda msg: None, folders)
    assert {r["structure"] for r in saved["rows"]} == {v.name for v in engine.variants()}
    assert saved["disagreements"] == []
    # the section reads what the runner saved, through JSON
    page, saved = _section_through_json(exp_thesis, saved, cfg, folders)
    assert page.body[0] == "## 1. The thesis's benchmark, redone"
    assert (folders.img / "thesis_mrays_vs_grid.png").exists()
    assert page.targets and page.shows and page.peers


def test_interleaved_rounds_call_every_contender_once_a_round_in_turn():
    calls = []
    res = common.interleaved_rounds({"a": lambda: calls.append("a") or 1, "b": lambda: calls.append("b") or 2}, 3)
    assert calls == ["a", "b"] * 4  # the warm-up, then 3 rounds
    assert {k: (len(ts), last) for k, (ts, last) in res.items()} == {"a": (3, 1), "b": (3, 2)}
    assert common.interleaved({"a": lambda: 0}, 3)["a"][1] == 0


def test_paired_round_ratios_divide_within_each_round():
    from bench.exp_speedups import _round_ratios, _spread

    def row(structure, pose, ms):
        return {"grid": 512, "width": 100, "height": 10, "camera": "path", "pose": pose,
                "structure": structure, "what": "coarse", "round_ms": ms}
    # pose 0 twice as slow in round 2 for both contenders: each round divides that round's own times
    rows = [row("a", 0, [1.0, 2.0]), row("b", 0, [2.0, 4.0]), row("a", 1, [1.0, 1.0]), row("b", 1, [1.0, 1.0])]
    ratios = _round_ratios(rows, {"structure": "a"}, {"structure": "b"}, grid=512, what="coarse")
    # round 1: mean(1.0, 1.0) / mean(0.5, 1.0) Mrays/s; round 2: mean(0.5, 1.0) / mean(0.25, 1.0)
    assert ratios == [1.0 / 0.75, 0.75 / 0.625]
    assert _spread(ratios) == " (rounds 1.20-1.33)"
    del rows[0]["round_ms"]  # results saved before rounds were kept: no spread, no error
    assert _round_ratios(rows, {"structure": "a"}, {"structure": "b"}, grid=512) == [] and _spread([]) == ""


def test_the_host_probe_is_timed_and_the_page_prints_it():
    assert common.host_probe(repeats=1, steps=10_000) > 0
    header = "\n".join(report._header({"probe_ms": {"speedups": (20.04, 31.26)}}))
    assert "**Host probe**" in header and "speedups 20.0 -> 31.3" in header
    assert "Host probe" not in "\n".join(report._header({}))  # results saved before it was recorded


def test_the_thesis_ratio_per_round_follows_the_table_and_the_target():
    # two models, two rounds: (k3tree round_ms, octree round_ms) each
    pairs = [([1.0, 2.0], [2.0, 2.0]), ([4.0, 1.0], [4.0, 2.0])]
    table_rounds, target_rounds = exp_thesis._round_ratios(pairs)
    # table: mean of Mrays/s over mean of Mrays/s; target: mean of the models' ratios
    assert table_rounds == [(1.0 + 0.25) / (0.5 + 0.25), (0.5 + 1.0) / (0.5 + 0.5)]
    assert target_rounds == [(2.0 + 1.0) / 2, (1.0 + 2.0) / 2]
    assert exp_thesis._round_ratios([([1.0], None)]) == ([], [])


def _http_row(structure, camera, total):
    return {"structure": structure, "camera": camera, "mode": "shaded", "grid": 512, "width": 640, "height": 480,
            "cache": "hit", "png_bytes": 60000, "total_ms": total, "render_ms": [t - 3 for t in total],
            "encode_ms": [2.0] * len(total), "wall_ms": [t + 5 for t in total]}


def test_the_http_target_reads_the_default_cameras_median_frame():
    """The HTTP section's target holds when every structure's median X-Total-Ms of the default
    camera is within the bound; a slow path pose is reported beside it, not judged."""
    from bench import exp_http

    ok = {"rows": [_http_row("octree", "framing", [12.0, 40.0, 13.0]), _http_row("k3tree", "framing", [14.0] * 3),
                   _http_row("k3tree", "path 0", [35.0] * 3)]}
    page = report.Page({"http": ok}, {}, None)
    exp_http.report(page, ok)
    (name, met, figures), = page.targets
    assert met and "octree 13.0 ms" in figures and "35.0" in figures and "30 ms" in name
    slow = {"rows": [_http_row("octree", "framing", [12.0] * 3), _http_row("k3tree", "framing", [29.0, 31.0, 31.0])]}
    page = report.Page({"http": slow}, {}, None)
    exp_http.report(page, slow)
    assert page.targets[0][1] is False
    # a quick run's grid is not the target's: the section, but no verdict
    quick = {"rows": [dict(_http_row("k3tree", "framing", [9.0] * 3), grid=256)]}
    page = report.Page({"http": quick}, {}, None)
    exp_http.report(page, quick)
    assert page.body and not page.targets


def test_the_machine_line_names_the_cpus_generation_where_linux_tells_it():
    import platform
    from pathlib import Path

    info = Path("/proc/cpuinfo")
    name = common.cpu_name()
    if not info.exists():  # not Linux: the platform's own name, with nothing Linux would tell
        assert name.startswith(platform.processor() or "unknown")
        return
    fields = dict(line.split(":", 1) for line in info.read_text().splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    assert name.startswith(fields.get("model name", ""))
    if "cpu family" in fields and "model" in fields:
        assert f"family {fields['cpu family']} model {fields['model']}" in name


# ---------------------------------------------------------------- the secondary-ray experiment (issue 27)

def _tiny_bunny(n=32, w=48, h=36):
    from bench import exp_secondary
    mesh = common.load_models(["bunny"])[0].mesh
    s = engine.build(engine.voxelize(mesh, n), "k3tree")
    return exp_secondary, mesh, s, engine.Camera.framing(mesh.bounds, w, h)


def test_the_recorded_secondary_rays_recast_to_the_frames_own_answers():
    """The rays the experiment times alone are the frame's: recast through engine.cast_grid,
    as many hit as the frame's pixels say were blocked (shadows: lit without them, black with
    them at ambient 0; AO: 16 rays a hit, the grey of ambient 1 is 255 * (1 - blocked / 16))."""
    E, mesh, s, cam = _tiny_bunny()
    white = (255, 255, 255)
    # a huge intensity: a pixel is white wherever the sun's Lambert term is above 0 at all
    sun = engine.Light(direction=E.SUN, intensity=1e9)
    lit = engine.render(s, cam, "shaded", engine.Scene(lights=(sun,), ambient=0.0, color=white)).rgb[..., 0] > 0
    # the frames' default origins (mostly lifted), and rays that all leave a face (exclusive)
    for origin, kinds in (("offset", {"origin", "shadow"}), ("face", {"shadow"})):
        sc = engine.Scene(lights=(engine.Light(direction=E.SUN, intensity=1e9, shadows=True),), ambient=0.0,
                          color=white, secondary_origin=origin)
        casts, rays = E.frame_casts(s, cam, sc)
        dark = engine.render(s, cam, "shaded", sc).rgb[..., 0] == 0
        assert set(casts) == kinds and rays["shadow"] > 100
        assert E.recast(s, casts["shadow"]) == int((lit & dark).sum()) > 0
    sc = engine.Scene(lights=(), ambient=1.0, color=white, ao_samples=16)
    casts, rays = E.frame_casts(s, cam, sc)
    grey = engine.render(s, cam, "shaded", sc)
    hit = np.isfinite(grey.depth)
    blocked = np.rint((1.0 - grey.rgb[..., 0][hit] / 255.0) * 16).astype(int).sum()
    assert rays["ao"] == 16 * rays["origin"] and E.recast(s, casts["ao"]) == blocked > 0
    assert E.recast(s, casts["ao"], windowed=True) == blocked  # through the AO windows (ao_window)


def test_embree_casts_the_mesh_renderers_rays_from_its_own_hits():
    """Embree's secondary rays: one towards the sun a hit whose triangle faces it, one ending
    at the point light a hit that faces it, 16 AO rays a hit within the radius, all from just
    off the triangle's camera side (through common.MeshRaycaster: Open3D, else trimesh)."""
    E, mesh, s, cam = _tiny_bunny()
    from bench.exp_effects_mesh import MeshTruth
    truth = MeshTruth(mesh.triangles)
    diag = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    light = E.point_light(mesh)
    rays = E.embree_rays(truth, diag, cam, light, 0.25, 16)
    o, d = cam.rays()
    t, n = truth.first_hits(o, d)
    hit = np.isfinite(t)
    toward = -np.asarray(E.SUN) / np.linalg.norm(E.SUN)
    assert rays["primary"][0].shape == (48 * 36, 3) and rays["primary"][2] == np.inf
    so, sd, tfar = rays["shadow"]
    assert tfar == np.inf and len(so) == int((n[hit] @ toward > 0).sum()) < hit.sum()
    assert np.allclose(sd, toward)
    po, pd, tfar = rays["point"]
    assert tfar == 1.0 and np.allclose(po + pd, light) and 0 < len(po) < hit.sum()
    ao, ad, tfar = rays["ao"]
    assert tfar == 0.25 and len(ao) == 16 * hit.sum() and np.allclose(np.linalg.norm(ad, axis=1), 1.0)
    # the origins lie off the surface on the camera's side: a ray back to the eye is free
    surf = o[hit] + t[hit, None] * d[hit]
    assert np.allclose(np.linalg.norm(ao[::16] - surf, axis=1), 1e-4 * diag)
    assert (np.einsum("ij,ij->i", ao[::16] - surf, d[hit]) < 0).all()


def _secondary_rows(ours: dict, theirs: dict, grid=512):
    """Saved rows of one model and grid: per (camera, frame) voxcast's ms (k3tree) and Embree's."""
    rows = []
    for cam in ("framing", "path"):
        for frame in ("shadows", "ao", "depth"):
            for who, ms in (("k3tree", ours[cam, frame]), ("embree", theirs[cam, frame])):
                rows.append({"model": "bunny", "grid": grid, "width": 640, "height": 480, "camera": cam,
                             "pose": cam, "structure": who, "what": f"frame:{frame}", "frame_ms": ms,
                             "round_ms": [ms, ms], "rays": {}})
    return rows


def test_the_secondary_targets_are_embrees_time_over_voxcasts_at_least_one_and_a_half():
    from bench import exp_secondary as E
    theirs = {(c, fr): 30.0 for c in ("framing", "path") for fr in ("shadows", "ao", "depth")}
    ours = {k: 20.0 for k in theirs}  # exactly 1.5x Embree everywhere: met
    page = report.Page({}, {}, None)
    E._targets(page, _secondary_rows(ours, theirs), ["bunny"], [512], ["k3tree"], "640x480")
    assert [(name.split(" at least")[0], met) for name, met, _ in page.targets] == [
        ("a frame with sun shadows", True), ("a frame with 16 AO rays a pixel", True), ("a depth frame", True)]
    assert "bunny path k3tree k=2 1.50x (20.0 vs 30.0 ms)" in page.targets[0][2]
    ours["path", "ao"] = 20.5  # one camera of one frame kind short of it: that target alone is not met
    page = report.Page({}, {}, None)
    E._targets(page, _secondary_rows(ours, theirs), ["bunny"], [512], ["k3tree"], "640x480")
    assert [met for _, met, _ in page.targets] == [True, False, True]
    # the depth target holds at 512^3 and 1024^3 only; the others at every grid
    page = report.Page({}, {}, None)
    E._targets(page, _secondary_rows(ours, theirs, grid=256), ["bunny"], [256], ["k3tree"], "640x480")
    assert [name.split(" at least")[0] for name, _, _ in page.targets] == [
        "a frame with sun shadows", "a frame with 16 AO rays a pixel"]


def test_the_secondary_experiment_runs_on_a_tiny_grid_and_writes_its_section(tmp_path):
    from bench import exp_secondary as E
    cfg = dict(E.CONFIG["quick"], models=["bunny"], grids=[16], resolution=(32, 24), poses=1, repeats=1)
    saved = E.run(cfg, common.load_models(["bunny"]), lambda msg: None, common.Folders(tmp_path))
    whats = {f"frame:{fr}" for fr in E.FRAMES} | {f"kind:{k}" for k in E.KINDS}
    assert 16 not in cfg["ablation_grids"]  # no ablation rows at this grid
    for t in ("octree", "k3tree"):
        for cam in ("framing", "path"):
            assert {r["what"] for r in saved["rows"] if (r["structure"], r["camera"]) == (t, cam)} == whats
    embree = [r for r in saved["rows"] if r["structure"] == "embree"]
    if common.open3d_module() is not None:
        assert {r["what"] for r in embree} == {f"frame:{fr}" for fr in E.FRAMES} | {
            f"kind:{k}" for k in E.KINDS if k != "probe"}
    else:  # no Open3D (the test extras leave it out): voxcast's side alone
        assert embree == []
    save_results(tmp_path / "results", E.NAME, dict(saved, config=cfg))
    saved = report.load(tmp_path / "results", E.NAME)
    page = report.Page({E.NAME: saved}, {}, common.Folders(tmp_path))
    E.report(page, saved)
    assert page.body[0].startswith("## Secondary rays against Embree")
    assert len([b for b in page.body if b.startswith("| model | grid | camera | structure |")]) == 2
    assert bool(page.targets) == (common.open3d_module() is not None)


def test_the_secondary_ablation_turns_each_speed_up_off_alone_and_tables_it(tmp_path):
    """At an ablation grid every speed-up of engine.effects.SECONDARY_SPEEDUPS gets a shadow and
    an AO frame row with it off alone (and only it: the switches are all on around each), and
    the section's third table gives each its frame time over the all-on frame's."""
    from bench import exp_secondary as E
    from engine import effects
    seen = []
    real = engine.render

    def recording(*a, **k):
        seen.append(dict(effects.SECONDARY_SPEEDUPS))
        return real(*a, **k)

    cfg = dict(E.CONFIG["quick"], models=["bunny"], grids=[16], resolution=(32, 24), poses=0, repeats=1,
               ablation_grids=[16], structures=["k3tree"])
    E.engine.render = recording
    try:
        saved = E.run(cfg, common.load_models(["bunny"]), lambda msg: None, common.Folders(tmp_path))
    finally:
        E.engine.render = real
    offs = {r["what"] for r in saved["rows"] if r["what"].startswith("off:")}
    assert offs == {f"off:{sw}:{fr}" for sw in effects.SECONDARY_SPEEDUPS for fr in E.ABLATION_FRAMES}
    assert all(effects.SECONDARY_SPEEDUPS.values())
    assert {tuple(k for k, on in sw.items() if not on) for sw in seen} == {()} | {(k,) for k in effects.SECONDARY_SPEEDUPS}
    rows = [dict(r, frame_ms=10.0) if r["what"] == "frame:shadows" else r for r in saved["rows"]]
    rows = [dict(r, frame_ms=15.0) if r["what"] == "off:view_cache:shadows" else r for r in rows]
    page = report.Page({}, {}, None)
    E._ablation(page, rows, ["bunny"], [16], ["k3tree"])
    assert page.body[0].startswith("What each secondary speed-up buys")
    head, _, line = page.body[2].splitlines()[:3]
    cells = dict(zip([c.strip() for c in head.split("|")], [c.strip() for c in line.split("|")]))
    assert cells["view_cache (sun shadows)"] == "1.50x (15.0 ms)"


def test_a_partial_rerun_keeps_the_models_the_kept_sections_measured(tmp_path, monkeypatch):
    """``--only`` reruns some sections into the saved study: the header still names the models
    of the others (a rerun without --models-dir loads no city-thesis, which the thesis's kept
    section measured)."""
    import json
    import types

    import bench.__main__ as runner

    def fake(name):
        return types.SimpleNamespace(NAME=name, CONFIG={"quick": {}, "full": {}},
                                     run=lambda cfg, models, log, folders: {"rows": []},
                                     report=lambda page, saved: None)
    monkeypatch.setattr(runner, "EXPERIMENTS", (fake("kept"), fake("rerun")))
    monkeypatch.setattr(runner.engine, "warm_up", lambda: 0.0)  # no kernel is timed here
    monkeypatch.setattr(runner.common, "host_probe", lambda: 1.0)
    (tmp_path / "results").mkdir()
    before = {"command": "python -m bench --full", "seconds": {"kept": 1.0},
              "models": [{"name": "city-thesis", "triangles": 3, "source": "elsewhere", "camera_path": "p"}]}
    (tmp_path / "results" / "meta.json").write_text(json.dumps(before))
    assert runner.main(["--quick", "--only", "rerun", "--out", str(tmp_path)]) == 0
    meta = json.loads((tmp_path / "results" / "meta.json").read_text())
    assert [m["name"] for m in meta["models"]] == runner.MODELS["quick"] + ["city-thesis"]
    assert meta["command"] == before["command"] and set(meta["seconds"]) == {"kept", "rerun"}


def test_the_brute_force_mesh_caster_hits_a_square_where_it_is():
    """The last fallback of common.MeshRaycaster (no Open3D, no rtree: CI's test extra): a
    square of two triangles at z = 2 is hit at t = 2 inside it and on its edges and shared
    diagonal, missed outside it and by rays along its plane or turned away, first hits first."""
    sq = np.array([[[0, 0, 2], [1, 0, 2], [1, 1, 2]], [[0, 0, 2], [1, 1, 2], [0, 1, 2]]], float)
    far = sq + [0, 0, 3]  # a second square behind the first
    tris = np.concatenate([far, sq])
    xy = np.array([[0.25, 0.1], [0.5, 0.5], [1.0, 0.5], [0.0, 0.0], [0.7, 0.3], [1.5, 0.5], [-0.01, 0.5]])
    o = np.column_stack([xy, np.zeros(len(xy))])
    d = np.tile([0.0, 0.0, 1.0], (len(xy), 1))
    t, tri = common._brute_force_hits(tris, o, d, chunk=3)
    assert t.tolist() == [2.0] * 5 + [np.inf] * 2
    assert set(tri[:5].tolist()) <= {2, 3} and tri[5:].tolist() == [-1, -1]
    away = common._brute_force_hits(tris, o[:2], -d[:2])
    along = common._brute_force_hits(tris, np.array([[-1.0, 0.5, 2.0]]), np.array([[1.0, 0.0, 0.0]]))
    assert away[0].tolist() == [np.inf, np.inf] and along[0].tolist() == [np.inf]


def test_the_fidelity_experiment_measures_both_surfaces_on_a_tiny_grid_and_writes_its_section(tmp_path):
    """Both cameras, both surfaces: the contour rows are the contour surface's (nearer the mesh
    than the voxels', a silhouette at least as tight, 2 bytes a voxel more), the edge rows
    both surfaces', and the section prints them with the contour targets and the sentence."""
    from bench import exp_fidelity as E
    cfg = dict(E.CONFIG["quick"], grids=[16], resolution=(32, 24), poses=1, repeats=1, edge_grids=[16],
               coverage_grid=2)
    folders = common.Folders(tmp_path)
    saved = E.run(cfg, common.load_models(["bunny"]), lambda msg: None, folders)
    rows = {(r["camera"], r["surface"]): r for r in saved["rows"]}
    assert set(rows) == {(c, s) for c in ("framing", "path") for s in engine.SURFACES}
    for cam in ("framing", "path"):
        v, c = rows[cam, "voxel"], rows[cam, "contour"]
        assert v["structures_agree"] and c["structures_agree"]
        assert c["depth_err_mean_vox"] < v["depth_err_mean_vox"] / 2, cam
        assert c["depth_err_p95_vox"] < v["depth_err_p95_vox"], cam
        assert c["depth_err_median_vox"] < v["depth_err_median_vox"] < v["depth_err_mean_vox"] * 2, cam
        assert v["depth_err_over_3vox_pct"] > c["depth_err_over_3vox_pct"], cam
        assert c["silhouette_iou"] >= v["silhouette_iou"], cam
        assert c["voxels"] == v["voxels"] and c["k3_memory_bytes"] == v["k3_memory_bytes"]
        for key in E.STRUCTURES:
            assert c[f"{key}_bytes_per_voxel_more"] == 2.0
            assert c[f"{key}_total_bytes"] - v[f"{key}_total_bytes"] == 2 * c["voxels"]
            assert c[f"{key}_frame_ratio"] > 0 and c[f"{key}_cast_ratio"] > 0
            assert f"{key}_frame_ratio" not in v
    edges = {e["surface"]: e for e in saved["edge_rows"]}
    assert set(edges) == set(engine.SURFACES)
    assert edges["contour"]["edge_error"] < edges["voxel"]["edge_error"]
    page, saved = _section_through_json(E, saved, cfg, folders)
    assert page.body[0] == "## 4. Grid resolution vs fidelity"
    assert any(b.startswith("| model | grid | camera | surface |") for b in page.body)
    assert any(b.startswith("| model | grid | samples | surface |") for b in page.body)
    assert (folders.img / "fidelity.png").exists()
    names = [t for t, _, _ in page.targets]
    assert len(names) == 6 and names[0].startswith("contour depth error mean")
    assert any(s.startswith("bunny (path camera): contours at 16^3 reach") for s in page.shows)


def _fidelity_row(model, grid, surface, err_vox, iou=0.99, camera="path", p95_vox=None, frame_ratio=1.1,
                  total=None, ms=10.0):
    vs = 1.0 / grid
    row = {"model": model, "grid": grid, "camera": camera, "surface": surface, "voxels": 100, "voxel_size": vs,
           "extent": 1.0, "depth_err_mean": err_vox * vs, "depth_err_mean_vox": err_vox,
           "depth_err_median_vox": err_vox / 2,
           "depth_err_p95": (p95_vox or 2 * err_vox) * vs, "depth_err_p95_vox": p95_vox or 2 * err_vox,
           "silhouette_iou": iou, "k3_total_bytes": total or grid ** 2, "k3_render_ms": ms}
    if surface == "contour":
        row.update(k3_frame_ratio=frame_ratio, octree_frame_ratio=frame_ratio, k3_cast_ratio=frame_ratio,
                   octree_cast_ratio=frame_ratio, k3_bytes_per_voxel_more=2.0, octree_bytes_per_voxel_more=2.0)
    return row


def test_the_fidelity_targets_and_sentence_read_the_rows():
    """The contour targets: met at their bounds exactly, not met past them, n/a where the grids
    were not run; the sentence names the contour grid that reaches the finest voxel grid's
    depth error, with the memory and speed ratios of those two rows."""
    from bench import exp_fidelity as E
    voxels = [_fidelity_row("bunny", g, "voxel", 2.0, iou=0.9 + g / 1e4, ms=g / 8) for g in (64, 256, 1024)]
    # contours: 0.25 voxel at every grid (the bound), IoU at 256 equal to the voxels' at 1024
    contours = [_fidelity_row("bunny", g, "contour", 0.25, iou=0.9 + 1024 / 1e4 if g == 256 else 0.5, p95_vox=1.0,
                              frame_ratio=1.25, total=3 * g ** 2) for g in (64, 256, 1024)]
    edges = [{"model": "bunny", "grid": 512, "samples": 4, "surface": s, "edge_error": x, "edge_pixels": 9}
             for s, x in (("voxel", 0.4), ("contour", 0.12))]
    page = report.Page({}, {}, None)
    E.targets(page, voxels + contours, edges)
    assert [ok for _, ok, _ in page.targets] == [True] * 6
    assert "bunny 0.120 (voxels 0.400)" in page.targets[3][2]
    # a hair past each bound: that target alone is not met
    for i, key, x in ((0, "depth_err_mean_vox", 0.2501), (1, "depth_err_p95_vox", 1.001),
                      (2, "silhouette_iou", 0.9 + 1024 / 1e4 - 1e-6), (4, "k3_frame_ratio", 1.2501),
                      (5, "octree_bytes_per_voxel_more", 2.001)):
        rows = voxels + [dict(contours[0]), dict(contours[1]), contours[2]]
        rows[4][key] = x
        page = report.Page({}, {}, None)
        E.targets(page, rows, edges)
        assert [ok for _, ok, _ in page.targets] == [j != i for j in range(6)], key
    page = report.Page({}, {}, None)
    E.targets(page, voxels + contours, [dict(edges[1], edge_error=0.1201)])
    assert [ok for _, ok, _ in page.targets] == [True, True, True, False, True, True]
    # no 1024^3 voxel row, no edge rows: those two are n/a
    page = report.Page({}, {}, None)
    E.targets(page, voxels[:2] + contours, [])
    assert [ok for _, ok, _ in page.targets] == [True, True, None, None, True, True]
    # contours at 64^3 (0.25/64) beat voxels at 256^3 (2/256), not at 1024^3 (2/1024); at 256^3 they
    # reach 1024^3: the sentence takes 256 and 1024; voxels falling as 1/N meet 0.25/256 at 2048^3
    (s,) = E.actionable(voxels + contours)
    assert s.startswith("bunny (path camera): contours at 256^3 reach the mean depth error of voxels at 1024^3"
                        ", the finest grid measured, (0.00098 against 0.002 mesh units")
    assert "0.25 of their voxels against 2.00 of theirs; medians 0.125 and 1.00)" in s
    assert "in 1/5 of the k3tree's memory" in s  # 1024^2 / (3 x 256^2) = 5.3
    assert "at 12.8 times the speed" in s  # 1024 / 8 ms against 10 ms
    assert "voxels would need about 2,048^3 to match contours at 256^3" in s
    # contours at 256^3 0.6 voxel off (1/N from 1024^3 would meet them at 853^3): no extrapolation
    (s,) = E.actionable(voxels + [contours[0], dict(contours[1], depth_err_mean=0.6 / 256), contours[2]])
    assert s.startswith("bunny (path camera): contours at 1024^3 reach the mean depth error of voxels at 1024^3")
    assert "would need" not in s
    worse = [dict(r, depth_err_mean=1.0) for r in contours]
    assert E.actionable(voxels + worse) == ["bunny (path camera): contours at no grid measured reach the mean depth "
                                            "error of voxels at the same or a finer grid."]


def test_the_voxelization_contour_target_is_the_worst_ratio_of_the_engine_rows():
    from bench import exp_voxelize as E

    def row(model, grid, ratio, method="engine (exact SAT)"):
        return {"model": model, "grid": grid, "method": method, "seconds": 1.0, "seconds_contours": ratio,
                "contours_ratio": ratio}
    rows = [row("bunny", 256, 1.2), row("bunny", 1024, 1.5), row("bunny", 256, 9.0, "point sampling 1/vox2")]
    page = report.Page({}, {}, None)
    E._contour_target(page, rows)
    ((name, ok, figures),) = page.targets
    assert ok and name.startswith("voxelization with contours <= 1.5x")
    assert figures == "bunny 256^3 1.20x (1.200 vs 1.000 s), bunny 1024^3 1.50x (1.500 vs 1.000 s)"
    rows[0]["contours_ratio"] = 1.51  # one case past the bound
    page = report.Page({}, {}, None)
    E._contour_target(page, rows)
    assert [ok for _, ok, _ in page.targets] == [False]
    page = report.Page({}, {}, None)  # results saved before the contours were timed: no target
    E._contour_target(page, [{k: v for k, v in r.items() if "contours" not in k} for r in rows])
    assert page.targets == []
