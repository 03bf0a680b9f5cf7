PY ?= python

pytest:
	OMP_NUM_THREADS=1 $(PY) -m pytest -v --durations=15

lint:
	ruff check sb3_diffsubgoal tests benchmarks

format:
	ruff format sb3_diffsubgoal tests benchmarks
	ruff check --fix sb3_diffsubgoal tests benchmarks

commit-checks: lint pytest

.PHONY: pytest lint format commit-checks
