"""Bad input: one ``voxcast: error: ...`` line on stderr, a non-zero status, never a traceback."""

from __future__ import annotations

import random
import subprocess
import sys

import pytest

from voxcast.cli import main

from cli_support import ROOT, SMALL


@pytest.fixture
def garbage(tmp_path):
    path = tmp_path / "garbage.stl"
    path.write_bytes(random.Random(12).randbytes(37))
    return path


def one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("voxcast: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("args, status, says", [
    (["render", "no-such-mesh.stl"], 1, "no-such-mesh.stl: no such file, and not a built-in sample"),
    (["render", "teapot", "--eye", "1,2"], 2, "argument --eye: expected x,y,z"),
    (["render", "teapot", "--eye", "1,2,nan"], 2, "argument --eye: coordinates must be finite"),
    (["render", "teapot", "--background", "0,0,256"], 2, "argument --background: expected r,g,b"),
    (["render", "teapot", "--eye", "1,1,1", "--target", "1,1,1"], 1, "eye and target must differ"),
    (["render", "teapot", "--ao", "-1"], 1, "ao_samples"),
    (["render", "teapot", "--structure", "kdtree"], 2, "argument --structure: invalid choice"),
    (["stats", "teapot", "-r", "3"], 1, "resolution must be a power of two"),
    (["voxelize", "teapot", "-r", "3"], 1, "resolution must be a power of two"),
    (["bake", "teapot"], 2, "invalid choice: 'bake'"),
])
def test_bad_arguments(tmp_path, capsys, args, status, says):
    if args[0] != "stats":
        args = [*args, "-o", str(tmp_path / "out.png")]
    assert main(args) == status
    assert says in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "out.png").exists()


def test_a_garbage_file_names_the_file(garbage, tmp_path, capsys):
    assert main(["render", str(garbage), *SMALL, "-o", str(tmp_path / "out.png")]) == 1
    line = one_error_line(capsys.readouterr().err)
    assert str(garbage) in line and "not a mesh" in line


def test_an_output_folder_that_does_not_exist(tmp_path, capsys):
    assert main(["render", "teapot", *SMALL, "-o", str(tmp_path / "missing" / "out.png")]) == 1
    assert "does not exist" in one_error_line(capsys.readouterr().err)


def test_the_module_entry_point_exits_non_zero_without_a_traceback(garbage, tmp_path):
    run = subprocess.run([sys.executable, "-m", "voxcast", "stats", str(garbage)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 1 and run.stdout == ""
    one_error_line(run.stderr)


def test_help_has_examples(capsys):
    assert main(["render", "--help"]) == 0
    text = capsys.readouterr().out
    assert "examples:" in text and "voxcast render bunny -o bunny.png" in text
