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
