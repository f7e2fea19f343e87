# voxcast render service.
#   docker build -f docker/Dockerfile -t voxcast .          (from the repository root)
#   docker run -p 8000:8000 -v voxcast-data:/data voxcast
# or: docker compose -f docker/compose.yaml up
# BASE: any Debian-based image with Python >= 3.11 and pip (tests/docker builds on a local one).
ARG BASE=python:3.11-slim
FROM ${BASE}

# libgomp1: Numba's OpenMP threading layer, which the engine uses because it is safe
# for parallel kernels launched from several request threads at once.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 \
    && apt-get clean && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VOXCAST_DATA=/data \
    VOXCAST_MODELS=/app/models \
    NUMBA_CACHE_DIR=/app/numba-cache \
    VOXCAST_WORKERS=1 \
    PORT=8000

WORKDIR /app

# The same install as the Makefile (pip install of this project from pyproject.toml), without
# the test extra and not editable, in two layers that keep no build tree or cache. First the
# dependencies (and the build backend), read from pyproject.toml alone: the layer cache keeps
# this layer (400 MB, minutes to install) until pyproject.toml changes, so a change to the
# sources rebuilds only what follows. Then the sources with --no-deps (nothing to resolve or
# download). The sources (600 kB) go to /src, not /app: the server and the CLI then import the
# installed packages, the code the build's warm-up compiled, not a copy in the working directory.
COPY pyproject.toml /src/
RUN python -c "import tomllib; p = tomllib.load(open('/src/pyproject.toml', 'rb')); print('\n'.join(p['project']['dependencies'] + p['build-system']['requires']))" > /tmp/requirements.txt \
    && python -m pip install --no-cache-dir -r /tmp/requirements.txt \
    && rm -rf /tmp/requirements.txt /root/.cache

# What no source change touches (the user and its folders, the image's settings, the samples)
# comes before the sources, after the dependencies (whose layer a machine has cached stays valid):
# a source change then rebuilds only the sources' layers and the warm-up.
RUN useradd --system --uid 1000 --home-dir /app voxcast \
    && mkdir -p /data /app/numba-cache \
    && chown -R voxcast /data /app/numba-cache
# Declared after /data is made and given to voxcast: no later step writes there.
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD python -c "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/health' % os.environ.get('PORT', '8000'), timeout=4)"

# One worker by default: each request's kernels already run on every core, and each worker
# would keep its own memory cache (VOXCAST_CACHE_BYTES each) and voxelize a mesh again. It also
# starts fastest: on 2 cores a fresh container's first frame came 0.7 s after /health with one
# worker, 3.7-4.3 s with four loading their kernels at once. Several workers may share the data
# volume (the store's writes are atomic and content-addressed); scale by containers instead.
CMD ["sh", "-c", "exec python -m uvicorn service.app:app --host 0.0.0.0 --port \"$PORT\" --workers \"$VOXCAST_WORKERS\""]

# Built-in samples: every mesh file in models/ is served with its stem as id.
COPY models ./models

COPY README.md /src/
COPY engine /src/engine
COPY service /src/service
COPY voxcast /src/voxcast
RUN python -m pip install --no-cache-dir --no-deps --no-build-isolation /src && rm -rf /src /root/.cache

USER voxcast

# Compile every kernel the service uses into NUMBA_CACHE_DIR, by the same warm-up the server
# runs at startup (every structure variant, mode and effect pass), so a container's first frame
# does not compile. Numba keys cached code by the CPU it was compiled for: on a host of another
# CPU model the workers compile at startup instead (the log says "engine kernels ready in N s").
RUN python -c "import engine; print('engine kernels compiled in %.1f s' % engine.warm_up())"
