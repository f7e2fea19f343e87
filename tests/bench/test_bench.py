"""The study (bench/) cannot rot unseen: its page is what the committed results say, every
experiment has the shape the runner relies on, and one experiment runs end to end."""
import shutil

from bench import common, exp_thesis, report
from bench.__main__ import save_results
from bench.experiments import EXPERIMENTS

import engine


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
    save_results(folders.results, exp_thesis.NAME, dict(saved, config=cfg))
    saved = report.load(folders.results, exp_thesis.NAME)
    page = report.Page({exp_thesis.NAME: saved}, {}, folders)
    folders.img.mkdir()
    exp_thesis.report(page, saved)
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
