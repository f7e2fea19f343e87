"""``voxcast render --deadline-ms N``: the finest level predicted within N ms, and a line saying
what it gave; the frame written is the plain render at that resolution, byte for byte."""

from __future__ import annotations

import re

import pytest

from voxcast.cli import main

from cli_support import SMALL

SAYS = re.compile(r"^voxcast: deadline (\d+) ms: resolution (\d+) \(asked (\d+)\), ([0-9.]+) ms, (met|missed)$")


def _deadline_run(tmp_path, capsys, deadline: int, resolution: int, *extra: str) -> tuple[int, bytes]:
    out = tmp_path / f"deadline{deadline}.png"
    size = [a for a in SMALL if a not in ("-r", "32")]
    assert main(["render", "teapot", *size, "-r", str(resolution), *extra, "--deadline-ms", str(deadline),
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err.strip()
    m = SAYS.match(err)
    assert m, err
    asked_deadline, given, asked, ms, verdict = m.groups()
    assert (int(asked_deadline), int(asked)) == (deadline, resolution)
    assert verdict == ("met" if float(ms) <= deadline else "missed")  # what it says of its own time
    return int(given), out.read_bytes()


def _plain(tmp_path, resolution: int, *extra: str) -> bytes:
    out = tmp_path / f"plain{resolution}.png"
    size = [a for a in SMALL if a not in ("-r", "32")]
    assert main(["render", "teapot", *size, "-r", str(resolution), *extra, "-o", str(out)]) == 0
    return out.read_bytes()


def test_a_generous_deadline_gives_the_resolution_asked(tmp_path, capsys):
    given, png = _deadline_run(tmp_path, capsys, 60_000, 64)
    assert given == 64
    assert png == _plain(tmp_path, 64)


def test_a_tiny_deadline_gives_the_coarsest_level(tmp_path, capsys):
    given, png = _deadline_run(tmp_path, capsys, 1, 64)
    assert given == 16
    assert png == _plain(tmp_path, 16)


@pytest.mark.parametrize("bad", ["0", "60001", "soon"])
def test_a_bad_deadline_is_one_error_line(tmp_path, capsys, bad):
    assert main(["render", "teapot", "-o", str(tmp_path / "x.png"), "--deadline-ms", bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("voxcast: error: argument --deadline-ms: expected an integer from 1 to 60000") \
        and len(err.splitlines()) == 1, err
