# The two commands a newcomer needs (each creates .venv on first use):
#   make up     start the real-time system (simulator, link emulator, flight software, ground station)
#   make test   lint, type-check and run the whole test suite (installing Chromium for the browser tests)
.PHONY: up test lint typecheck test-deps bench venv clean

venv:
	@scripts/bootstrap.sh

up: venv
	.venv/bin/ofnav up

test: venv test-deps
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy
	@# The lockstep and unit tests on both cores, a file to a worker (its module fixtures with it);
	@# then the real-time ones alone, one after another, as their timing asks.
	.venv/bin/python -m pytest -m "not e2e" -n 2 --dist loadfile
	.venv/bin/python -m pytest -m e2e --durations=15

test-deps:
	@scripts/test_dependencies.sh

lint: venv
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .

typecheck: venv
	.venv/bin/mypy

bench: venv
	.venv/bin/python bench/sim_speed.py

clean:
	rm -rf .venv out .pytest_cache .ruff_cache .mypy_cache .hypothesis
