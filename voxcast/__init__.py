"""The ``voxcast`` command line: render, stats, voxelize and serve from a shell (see :mod:`voxcast.cli`)."""
