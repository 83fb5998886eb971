# Every target sets up its own virtual environment: nothing is installed by hand.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
VPLAN  := $(VENV)/bin/vplan
STAMP  := $(VENV)/.installed
OUT    ?= out
SCENE  ?= data/scenes/paper.json
POINTS ?= 60

.PHONY: setup test demo figures schemas lint typecheck bench clean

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

## The paper's figure set (section 4, Figs. 2-12) on the paper scene: plan and servo for
## every point count (exit 3 = did not converge is a result, not a failure), then figures.
FIGURE_POINTS ?= 0 30 40 50 60 80
FIGURES ?= $(OUT)/figures
RUNS := $(OUT)/paper-runs

figures: $(STAMP)
	$(VPLAN) simulate data/scenes/paper.json --out $(RUNS)
	$(VPLAN) reconstruct $(RUNS)/features.json --out $(RUNS)/params.json
	for n in $(FIGURE_POINTS); do \
	  $(VPLAN) plan $(RUNS)/params.json --points $$n --out $(RUNS)/trajectory_$$n.csv || exit 1; \
	  $(VPLAN) servo $(RUNS)/trajectory_$$n.csv --scene data/scenes/paper.json \
	    --out $(RUNS)/run_$$n.mcap --summary $(RUNS)/summary_$$n.json || [ $$? -eq 3 ] || exit 1; \
	done
	$(VPLAN) figures $(foreach n,$(FIGURE_POINTS),$(RUNS)/run_$(n).mcap) \
	  $(foreach n,$(FIGURE_POINTS),-t $(RUNS)/trajectory_$(n).csv) \
	  $(foreach n,$(FIGURE_POINTS),--label "$(n) points") \
	  --scene data/scenes/paper.json --out $(FIGURES)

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
