# Two commands set everything up on a fresh machine: `make serve` and `make test`.
SHELL := /bin/bash
VENV := .venv
PORT ?= 8000
# The first Python >= 3.11 on PATH.
PYTHON ?= $(shell for p in python3.13 python3.12 python3.11 python3; do \
	command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null && { echo $$p; break; }; done)
# The service's own dependencies (`make serve`), then the tests' on top (`make test`): a server
# need not wait for pytest, Playwright, schemathesis, moto, matplotlib... to install.
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
# The engine's kernels compiled into Numba's on-disk cache (engine/__pycache__/numba-<digest of
# the engine's sources>), redone when an engine source changes.
WARM_STAMP := $(VENV)/.warmed
BENCH_STAMP := $(VENV)/.installed-bench
# Installs into the venv with uv where it can be had (the same wheels in ~5 s where pip takes
# ~25 s: most of a fresh clone's `make serve` before its kernels compile), else with pip.
comma := ,
UV_ENV := UV_HTTP_TIMEOUT=30 UV_NO_PROGRESS=1
define install
{ { $(VENV)/bin/python -m uv --version >/dev/null 2>&1 || $(VENV)/bin/python -m pip install --quiet uv; } && $(UV_ENV) $(VENV)/bin/python -m uv pip install --quiet --python $(VENV)/bin/python $(1); } || PIP_DISABLE_PIP_VERSION_CHECK=1 $(VENV)/bin/python -m pip install --quiet $(1)
endef

.PHONY: serve test load bench study venv clean

$(STAMP): pyproject.toml
	@test -n "$(PYTHON)" || { echo "voxcast needs Python >= 3.11 on PATH" >&2; exit 1; }
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(call install,-e .)
	touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	$(call install,-e '.[test]')
	touch $(TEST_STAMP)

# The kernels of a default first frame (voxelize, the k3-tree's coarse pass, cast and shading)
# compiled here, in two processes, rather than by the server at startup: on a fresh clone the
# server's background warm-up loads them from Numba's cache first, so its first frame does not
# wait for the compiler, then compiles the rest (other structures, modes, effects) behind it.
$(WARM_STAMP): $(STAMP) $(shell find engine -name '*.py')
	$(VENV)/bin/python -c "import engine; print('first frame kernels compiled in %.1f s' % engine.warm_up(first_frame_only=True, processes=2))"
	touch $(WARM_STAMP)

venv: $(WARM_STAMP)

serve: $(WARM_STAMP)
	$(VENV)/bin/python -m uvicorn service.app:app --host 127.0.0.1 --port $(PORT)

test: $(TEST_STAMP)
	$(VENV)/bin/python -m pytest -q

# A bounded loopback load test (its own uvicorn on 127.0.0.1): writes docs/load.md, fails on a 5xx,
# a lost upload or /health p99 over 100 ms.
load: $(TEST_STAMP)
	$(VENV)/bin/python -m service.loadtest

$(BENCH_STAMP): $(TEST_STAMP)
	$(call install,-e '.[test$(comma)bench]')
	-$(VENV)/bin/python -m pip install --quiet open3d || echo "open3d could not be installed: the study reports it as unavailable"
	@# Open3D's wheel links Debian's libusb; as root, install it when it is missing
	-@ldconfig -p | grep -q libusb-1.0 || { [ "$$(id -u)" = 0 ] && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libusb-1.0-0 >/dev/null; } || echo "libusb-1.0-0 is missing: Open3D will not load and the study says so"
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(VENV)/bin/python -m bench --quick

study: $(BENCH_STAMP)
	$(VENV)/bin/python -m bench --full

clean:
	rm -rf $(VENV) data .pytest_cache
