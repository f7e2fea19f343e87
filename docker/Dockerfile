# voxcast render service.
#   docker build -f docker/Dockerfile -t voxcast .          (from the repository root)
#   docker run -p 8000:8000 -v voxcast-data:/data voxcast
# or: docker compose -f docker/compose.yaml up
FROM python:3.11-slim

# libgomp1: Numba's OpenMP threading layer, which the engine uses because it is safe
# for parallel kernels launched from several request threads at once.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VOXCAST_DATA=/data \
    VOXCAST_MODELS=/app/models \
    NUMBA_CACHE_DIR=/app/numba-cache \
    VOXCAST_WORKERS=4 \
    PORT=8000

WORKDIR /app

# The same install as the Makefile (pip install of this project from pyproject.toml),
# without the test extra and not editable.
COPY pyproject.toml README.md ./
COPY engine ./engine
COPY service ./service
RUN python -m pip install --upgrade pip && python -m pip install .

# Built-in samples: every mesh file in models/ is served with its stem as id.
COPY models ./models

RUN useradd --system --uid 1000 --home-dir /app voxcast \
    && mkdir -p /data /app/numba-cache \
    && chown -R voxcast /data /app/numba-cache
USER voxcast

# Compile the engine's kernels once into NUMBA_CACHE_DIR so workers start warm
# (best effort: a failure here only means the first requests compile).
RUN python -c "import engine; m = engine.load_mesh('models/teapot.stl'); g = engine.voxelize(m, 16); \
cam = engine.Camera.framing(m.bounds, width=8, height=8); \
[engine.render(engine.build(g, k), cam, mode=md) for k in ('array', 'octree', 'k3tree') for md in ('shaded', 'depth', 'normals', 'jumps')]" \
    || echo "kernel warm-up skipped"

VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD python -c "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/health' % os.environ.get('PORT', '8000'), timeout=4)"

# Several worker processes share the data volume (the store's writes are atomic
# and content-addressed); each worker keeps its own in-memory cache.
CMD ["sh", "-c", "exec python -m uvicorn service.app:app --host 0.0.0.0 --port \"$PORT\" --workers \"$VOXCAST_WORKERS\""]
