# The two commands: `make run` and `make test`. Both create .venv and install on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: run demo test lint typecheck docs bench bench-d3rlpy install clean docker-base docker

install: $(STAMP)

# Re-installs when the project's dependencies change.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Main job on embedded defaults: the REST API on 127.0.0.1:8000 with embedded worker
# processes and a SQLite database under data/; prints a fresh admin API key on first start.
run: $(STAMP)
	$(BIN)/pumpsched serve

# The two-day demo simulation of the Worms reference network with the example schedule.
demo: $(STAMP)
	$(BIN)/pumpsched simulate --schedule data/examples/demo_schedule.csv \
		--start 2026-06-01T00:00 --days 2 --out data/runs/demo.csv

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

# The documentation site (mkdocs.yml, docs/) into build/site; --strict: a broken link, a
# missing anchor or a page left out of the nav fails (no --quiet: it hides the warnings that
# --strict counts). Offline: docs/hooks.py renders the API page from the app's OpenAPI.
DOCS_SITE ?= build/site
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir $(DOCS_SITE)

# The browser tests (tests/test_dashboard.py) drive Debian's chromium: installed here if missing.
# pytest runs on TEST_WORKERS processes (pytest-xdist), a test file per worker at a time.
TEST_WORKERS ?= 2
test: lint typecheck docs
	@test -x /usr/bin/chromium || if [ "$$(id -u)" = 0 ]; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	else echo "make test: /usr/bin/chromium is missing, so the browser tests are skipped;" \
		"install it with: sudo apt-get install -y chromium"; fi
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

# d3rlpy for the BCQ and CQL comparisons, in an environment of its own (it pins gymnasium 1.0.0).
D3RLPY_VENV ?= .venv-d3rlpy
D3RLPY_STAMP := $(D3RLPY_VENV)/.installed-stamp
bench-d3rlpy: $(D3RLPY_STAMP)
$(D3RLPY_STAMP): benchmarks/requirements-d3rlpy.txt
	test -x $(D3RLPY_VENV)/bin/python || $(PYTHON) -m venv $(D3RLPY_VENV)
	$(D3RLPY_VENV)/bin/python -m pip install --quiet -r benchmarks/requirements-d3rlpy.txt
	touch $(D3RLPY_STAMP)

# The 3-year reference data set (seed 0) and its transitions, for the benchmarks.
WORMS := data/generated/worms
$(WORMS)/transitions-pi2.npz: | $(STAMP)
	$(BIN)/pumpsched data generate --years 3 --seed 0 --out $(WORMS) --overwrite
	$(BIN)/pumpsched data transitions $(WORMS)

bench: $(STAMP) $(D3RLPY_STAMP) $(WORMS)/transitions-pi2.npz
	$(BIN)/python benchmarks/bench_simulator.py
	$(BIN)/python benchmarks/bench_data.py
	$(BIN)/python benchmarks/bench_replay.py
	$(BIN)/python benchmarks/bench_training.py
	$(BIN)/python benchmarks/bench_simil.py
	$(BIN)/python benchmarks/bench_sampling.py
	$(BIN)/python benchmarks/bench_evaluation.py
	$(BIN)/python benchmarks/bench_optimum.py
	$(BIN)/python benchmarks/bench_api.py
	$(BIN)/python benchmarks/bench_forecast.py
	$(BIN)/python benchmarks/bench_mpc.py

clean:
	rm -rf $(VENV) $(D3RLPY_VENV) .pytest_cache .mypy_cache .ruff_cache

# The Docker image (see the Dockerfile). `make docker-base`: a Debian bookworm base image,
# pumpsched-base:bookworm, built with debootstrap, for machines without Docker Hub.
# `make docker`: the image pumpsched, with the CPU torch wheel from /opt/wheels (if there)
# in docker/wheels/; BASE=pumpsched-base:bookworm for the local base, DOCKER_BUILD_ARGS for
# more, e.g. '--build-arg PIP_NO_INDEX=1' to install from docker/wheels/ only.
BASE ?= python:3.11-slim
DOCKER_BUILD_ARGS ?=
docker-base:
	docker/base-from-debian.sh pumpsched-base:bookworm

docker:
	for w in /opt/wheels/torch-2.13.0+cpu*.whl; do test ! -f "$$w" || cp -u "$$w" docker/wheels/; done
	docker build --build-arg BASE=$(BASE) $(DOCKER_BUILD_ARGS) -t pumpsched .
