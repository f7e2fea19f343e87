"""The study's experiments, in the order they run and their sections appear in docs/study.md.

Each is a module with ``NAME`` (its results file, docs/results/NAME.json, and its name for
``--only``), ``CONFIG`` ({"quick": {...}, "full": {...}}: its part of the two runs),
``run(cfg, models, log, folders) -> dict`` (the saved results: "rows" and whatever its
section needs) and ``report(page, saved)`` (its section of the page, from those results).
A new experiment is its module plus its line here.
"""
from __future__ import annotations

from . import (exp_effects, exp_effects_mesh, exp_fidelity, exp_headline, exp_http, exp_secondary, exp_speedups,
               exp_thesis, exp_traversal, exp_voxelize)

EXPERIMENTS = (exp_thesis, exp_headline, exp_speedups, exp_traversal, exp_voxelize, exp_fidelity, exp_effects, exp_effects_mesh,
               exp_secondary, exp_http)
