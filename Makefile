# Every target sets up its own virtual environment: nothing is installed by hand.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
VPLAN  := $(VENV)/bin/vplan
STAMP  := $(VENV)/.installed
OUT    ?= out
SCENE  ?= data/scenes/paper.json
POINTS ?= 60

.PHONY: setup test demo schemas lint typecheck bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

## The test suite (CI runs exactly this).
test: $(STAMP)
	$(PY) -m pytest -q -n 2

## The main job on the shipped paper scene.
demo: $(STAMP)
	$(VPLAN) simulate $(SCENE) --out $(OUT)/paper
	$(VPLAN) reconstruct $(OUT)/paper/features.json --out $(OUT)/paper/params.json
	$(VPLAN) plan $(OUT)/paper/params.json --points $(POINTS) --out $(OUT)/paper/trajectory.csv

## Regenerate schemas/*.json from the pydantic models.
schemas: $(STAMP)
	$(PY) -m vplan_cli.io.schemas schemas

lint: $(STAMP)
	$(VENV)/bin/ruff check vplan_cli tests benchmarks

typecheck: $(STAMP)
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) benchmarks/bench_plan.py

clean:
	rm -rf $(VENV) $(OUT)
