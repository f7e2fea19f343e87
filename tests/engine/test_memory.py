"""engine.retain_freed_memory: glibc's malloc keeps a frame's freed arrays for the next frame."""
import subprocess
import sys

# in a child process: the setting is process-wide and must not leak into the other tests
_CHILD = """
import platform, numpy as np, engine
grid = engine.VoxelGrid.from_coords(np.array([[1, 2, 3], [4, 4, 4], [0, 7, 7]]), 8)
s = engine.build(grid, "octree")
cam = engine.Camera((-4.0, 9.0, 12.0), (4.0, 4.0, 4.0), width=64, height=48)
before = engine.render(s, cam, mode="depth")
applied = engine.retain_freed_memory()
frames = [engine.render(s, cam, mode="depth") for _ in range(3)]
same = all(np.array_equal(f.rgb, before.rgb) and np.array_equal(f.depth, before.depth) for f in frames)
print(applied, same, platform.libc_ver()[0] or "other")
"""


def test_applies_on_glibc_and_changes_no_frame():
    out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, check=True).stdout.split()
    applied, same, libc = out[-3:]
    assert same == "True"
    assert applied == ("True" if libc == "glibc" else "False")
