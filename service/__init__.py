"""voxcast HTTP render service: a thin FastAPI layer over :mod:`engine`.

Run it with ``uvicorn service.app:app`` (``make serve``).
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("voxcast")
except PackageNotFoundError:  # running from a checkout that was never installed
    __version__ = "0.0.0+unknown"
