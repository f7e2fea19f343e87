"""Generate ``menger.stl``: a level-3 Menger sponge as a binary STL.

The sponge is the 27x27x27 arrangement of 8000 unit cubes that survive three
rounds of removing the centre cube and the six face centres. Only the outer
faces are written: a face shared by two filled cubes is dropped, so the
surface is closed (watertight) and has no internal walls. Each unit square
face becomes two triangles wound counter-clockwise seen from outside.

Coordinates are integers in [0, 27] (exact in float32), so many triangles lie
exactly on voxel cell planes at power-of-two resolutions: a hard case for a
voxelizer on purpose.

    python models/make_menger.py            # writes models/menger.stl
    python models/make_menger.py out.stl --level 2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh


def filled_cells(level: int) -> np.ndarray:
    """Boolean (n, n, n) occupancy of the sponge, n = 3**level."""
    n = 3**level
    idx = np.arange(n)
    # digits[d, i] = d-th base-3 digit of i
    digits = np.stack([(idx // 3**d) % 3 for d in range(level)])
    ones = (digits == 1).astype(np.int8)  # (level, n)
    count = ones[:, :, None, None] + ones[:, None, :, None] + ones[:, None, None, :]
    # A cell is removed when, at some digit position, two or more of its
    # coordinates have the digit 1.
    return ~(count >= 2).any(axis=0)


# For each of the six face directions: the axis, the side, and the four
# corners of the unit square (offsets from the cube's min corner) in
# counter-clockwise order seen from outside the cube.
_FACES = [
    (0, -1, [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)]),
    (0, +1, [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)]),
    (1, -1, [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)]),
    (1, +1, [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)]),
    (2, -1, [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)]),
    (2, +1, [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]),
]


def sponge_triangles(level: int) -> np.ndarray:
    """float32 (t, 3, 3) triangles of the sponge's outer surface."""
    occ = filled_cells(level)
    padded = np.pad(occ, 1, constant_values=False)
    cells = np.argwhere(occ)  # (m, 3), sorted, deterministic
    tris = []
    for axis, side, corners in _FACES:
        step = np.zeros(3, dtype=np.int64)
        step[axis] = side
        nb = cells + step + 1  # index into the padded grid
        exposed = cells[~padded[nb[:, 0], nb[:, 1], nb[:, 2]]]
        quad = exposed[:, None, :] + np.asarray(corners)[None, :, :]  # (e, 4, 3)
        tris.append(quad[:, [0, 1, 2]])
        tris.append(quad[:, [0, 2, 3]])
    return np.concatenate(tris).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default=str(Path(__file__).with_name("menger.stl")))
    parser.add_argument("--level", type=int, default=3)
    args = parser.parse_args()

    tris = sponge_triangles(args.level)
    mesh = trimesh.Trimesh(
        vertices=tris.reshape(-1, 3), faces=np.arange(len(tris) * 3).reshape(-1, 3), process=False
    )
    data = trimesh.exchange.stl.export_stl(mesh)
    # A fixed, recognisable header (trimesh's default is not guaranteed stable).
    header = f"voxcast make_menger.py level {args.level}".encode().ljust(80, b" ")
    data = header + data[80:]
    Path(args.out).write_bytes(data)
    print(f"{args.out}: level {args.level}, {int(filled_cells(args.level).sum())} cubes, "
          f"{len(tris)} triangles, {len(data)} bytes")


if __name__ == "__main__":
    main()
