# Developer commands, as in stable-baselines3's Makefile. Run from the repository root; `make check` is what a
# commit should pass (.ci/run runs the tests, the type check and both install checks).
PYTHON ?= python

.PHONY: pytest type lint format check-codestyle doc check-bare-wheel check-floors check

pytest:
	$(PYTHON) -m pytest

# mypy at the strictness of [tool.mypy] in pyproject.toml, on sb3_symvd/
type:
	$(PYTHON) -m mypy

lint:
	ruff check .

format:
	ruff check --fix .
	ruff format .

check-codestyle:
	ruff format --check .

doc:
	sphinx-build -W docs docs/_build/html

check-bare-wheel:
	bash scripts/check_bare_wheel.sh

check-floors:
	bash scripts/check_floors.sh

check: lint check-codestyle type
