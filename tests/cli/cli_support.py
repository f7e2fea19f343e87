"""Constants shared by the command-line tests (a unique module name: see tests/service/service_support.py)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TEAPOT = ROOT / "models" / "teapot.stl"
#: Small grids and frames keep every test well under a second once the kernels are compiled.
RESOLUTION = 32
SMALL = ["-r", str(RESOLUTION), "--width", "48", "--height", "36"]
