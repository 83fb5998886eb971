# Every target sets up its own virtual environment: nothing is installed by hand.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
VPLAN  := $(VENV)/bin/vplan
STAMP  := $(VENV)/.installed
OUT    ?= out
SCENE  ?= data/scenes/paper.json
POINTS ?= 60

.PHONY: setup test demo demo-workcell demo-inview figures schemas lint typecheck bench bench-sweep bench-accuracy bench-inview bench-noise bench-lens demo-lens bench-scaling bench-recording bench-pattern-fit bench-render bench-supersample clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

## The test suite (CI runs exactly this): ruff (lint and format), mypy --strict, then the tests.
## The dev tools are pinned to exact versions in pyproject.toml: a new release cannot turn CI red.
test: lint typecheck
	$(PY) -m pytest -q -n 2

## The main job on the shipped paper scene: simulate -> reconstruct -> plan -> servo, and a report.
demo: $(STAMP)
	$(VPLAN) simulate $(SCENE) --out $(OUT)/paper
	$(VPLAN) reconstruct $(OUT)/paper/features.json --out $(OUT)/paper/params.json
	$(VPLAN) plan $(OUT)/paper/params.json --points $(POINTS) --out $(OUT)/paper/trajectory.csv
	$(VPLAN) servo $(OUT)/paper/trajectory.csv --scene $(SCENE) --out $(OUT)/paper/run.mcap --summary $(OUT)/paper/summary.json
	@$(PY) -c "import json, sys; s = json.load(open(sys.argv[1])); \
	print('servo report ($(POINTS) points):', 'converged' if s['converged'] else 'NOT converged', '-', s['stop_detail']); \
	print(f\"  feature error {s['final_feature_error_px']:.4f} px, position {s['final_position_error_m']*1e3:.4f} mm, rotation {s['final_rotation_error_rad']*1e3:.4f} mrad\"); \
	print('  joints min', [round(x, 2) for x in s['joint_min']], 'max', [round(x, 2) for x in s['joint_max']], 'rad'); \
	print('  within the scene limits:', s['joints_within_limits'], '| within (-pi, pi):', s['joints_within_pi'], f\"| {s['time_per_iteration_us']:.0f} us/iteration\")" $(OUT)/paper/summary.json

## The paper's figure set (section 4, Figs. 2-12) on the paper scene: plan and servo for
## every point count (exit 3 = did not converge is a result, not a failure); the direct run
## again with the plain pseudo-inverse; the last count again with the paper's 0.1 px at the
## end of every period (--threshold 0.1) and planned about the paper's kappa = 0 centre;
## then every figure (fig2..fig12 by the paper's numbers, the rest by content) and
## REPRODUCTION.md, whose numbers come from these runs (template docs/REPRODUCTION.md.in).
FIGURE_POINTS ?= 0 30 40 50 60 80
FIGURES ?= $(OUT)/figures
SERVO_OPTS ?=
REPRODUCTION ?= REPRODUCTION.md
FIGURE_DPI ?= 150
RUNS := $(OUT)/paper-runs
FIG_SCENE := data/scenes/paper.json
LAST_POINTS := $(lastword $(FIGURE_POINTS))
FIG_SERVO = $(VPLAN) servo $(1) --scene $(FIG_SCENE) $(SERVO_OPTS) $(2) \
	  --out $(RUNS)/run_$(3).mcap --summary $(RUNS)/summary_$(3).json || [ $$? -eq 3 ]
FIG_RUNS = $(FIGURE_POINTS) 0_pinv threshold01 kappa0
FIG_TRAJ = $(FIGURE_POINTS) 0 $(LAST_POINTS) kappa0
FIG_LABELS = $(foreach n,$(FIGURE_POINTS),--label "$(n) points") \
	--label "0 points, plain pinv" --label "$(LAST_POINTS) points, threshold 0.1 px" \
	--label "$(LAST_POINTS) points, κ = 0 centre"

figures: $(STAMP)
	$(VPLAN) simulate $(FIG_SCENE) --out $(RUNS)
	$(VPLAN) reconstruct $(RUNS)/features.json --out $(RUNS)/params.json
	$(VPLAN) reconstruct $(RUNS)/features.json --center paper --out $(RUNS)/params_kappa0.json
	for n in $(FIGURE_POINTS); do \
	  $(VPLAN) plan $(RUNS)/params.json --points $$n --out $(RUNS)/trajectory_$$n.csv || exit 1; \
	  $(call FIG_SERVO,$(RUNS)/trajectory_$$n.csv,,$$n) || exit 1; \
	done
	$(VPLAN) plan $(RUNS)/params.json --points 0 --out $(RUNS)/trajectory_0.csv
	$(call FIG_SERVO,$(RUNS)/trajectory_0.csv,--inverse pinv,0_pinv)
	$(call FIG_SERVO,$(RUNS)/trajectory_$(LAST_POINTS).csv,--threshold 0.1,threshold01)
	$(VPLAN) plan $(RUNS)/params_kappa0.json --points $(LAST_POINTS) --out $(RUNS)/trajectory_kappa0.csv
	$(call FIG_SERVO,$(RUNS)/trajectory_kappa0.csv,,kappa0)
	$(VPLAN) figures $(foreach r,$(FIG_RUNS),$(RUNS)/run_$(r).mcap) \
	  $(foreach t,$(FIG_TRAJ),-t $(RUNS)/trajectory_$(t).csv) $(FIG_LABELS) \
	  --scene $(FIG_SCENE) --paper-figures --dpi $(FIGURE_DPI) --out $(FIGURES)
	$(PY) -m vplan_cli.reproduction --runs $(RUNS) --scene $(FIG_SCENE) \
	  --points "$(FIGURE_POINTS)" --figures $(FIGURES) --template docs/REPRODUCTION.md.in \
	  --out $(REPRODUCTION)

## The workcell scene through rendered 1280x1024 images and a recorded bag, end to end (to the servo).
## BAG=cell.bag (ROS1) by default; BAG=cell_mcap or BAG=cell_db BAG_STORAGE=sqlite3 for ROS2.
WORKCELL    ?= data/scenes/workcell.json
BAG         ?= cell.bag
BAG_STORAGE ?=
WC          := $(OUT)/workcell
demo-workcell: $(STAMP)
	$(VPLAN) simulate $(WORKCELL) --out $(WC)/sim --bag $(WC)/$(BAG) $(if $(BAG_STORAGE),--bag-storage $(BAG_STORAGE))
	$(VPLAN) capture $(WC)/$(BAG) --topic /camera/image_raw --camera-info /camera/camera_info \
	  --frame initial=0 --frame translated=1 --frame rotated=2 --frame desired=3 --frame rotated2=4 \
	  --out $(WC)/capture
	$(VPLAN) extract $(WC)/capture/capture.json --out $(WC)/features.json
	$(VPLAN) reconstruct $(WC)/features.json --out $(WC)/params.json
	$(VPLAN) plan $(WC)/params.json --points $(POINTS) --out $(WC)/trajectory.csv
	$(VPLAN) servo $(WC)/trajectory.csv --scene $(WORKCELL) --out $(WC)/run.mcap --summary $(WC)/summary.json

## Issue 12: the workcell with a desired pose whose default plan leaves the 1280x1024 image.
## plan --keep-in-view finds a rigid plan inside, the servo follows it; figure with the image drawn.
EDGE   ?= data/scenes/workcell_edge.json
IV     := $(OUT)/inview
MARGIN ?= 20
LENS_SCENE  ?= data/scenes/workcell_lens.json
LN          := $(OUT)/lens

demo-lens: $(STAMP)
	$(VPLAN) simulate $(LENS_SCENE) --out $(LN)/sim --bag $(LN)/cell.bag
	$(VPLAN) capture $(LN)/cell.bag --topic /camera/image_raw --camera-info /camera/camera_info \
	  --frame initial=0 --frame translated=1 --frame rotated=2 --frame desired=3 --frame rotated2=4 \
	  --out $(LN)/capture
	$(VPLAN) extract $(LN)/capture/capture.json --out $(LN)/features.json
	$(VPLAN) reconstruct $(LN)/features.json --out $(LN)/params.json
	$(VPLAN) plan $(LN)/params.json --points $(POINTS) --out $(LN)/trajectory.csv
	$(VPLAN) servo $(LN)/trajectory.csv --scene $(LENS_SCENE) --out $(LN)/run.mcap --summary $(LN)/summary.json
	$(VPLAN) simulate $(LENS_SCENE) --out $(LN)/uncalibrated --omit-lens
	$(VPLAN) reconstruct $(LN)/uncalibrated/features.json --out $(LN)/estimated.json --refine --distortion k1k2
	$(VPLAN) plan $(LN)/estimated.json --points $(POINTS) --out $(LN)/estimated.csv
	$(VPLAN) servo $(LN)/estimated.csv --scene $(LENS_SCENE) --out $(LN)/estimated.mcap --summary $(LN)/estimated_summary.json

demo-inview: $(STAMP)
	$(VPLAN) simulate $(EDGE) --out $(IV)/sim
	$(VPLAN) reconstruct $(IV)/sim/features.json --out $(IV)/params.json
	$(VPLAN) plan $(IV)/params.json --points $(POINTS) --out $(IV)/default.csv
	$(VPLAN) plan $(IV)/params.json --points $(POINTS) --keep-in-view auto --margin $(MARGIN) --out $(IV)/kept.csv
	$(VPLAN) servo $(IV)/kept.csv --scene $(EDGE) --out $(IV)/kept.mcap --summary $(IV)/kept.json
	$(PY) -m vplan_cli.plots.inview --default $(IV)/default.csv --kept $(IV)/kept.csv --run $(IV)/kept.mcap \
	  --size 1280x1024 --margin $(MARGIN) --out $(IV)/kept_in_view.png

## Regenerate schemas/*.json from the pydantic models.
schemas: $(STAMP)
	$(PY) -m vplan_cli.io.schemas schemas

LINTED := vplan_cli tests benchmarks data

lint: $(STAMP)
	$(VENV)/bin/ruff check $(LINTED)
	$(VENV)/bin/ruff format --check $(LINTED)

## mypy --strict over vplan_cli and tests (pyproject.toml [tool.mypy]), then over the
## README's python blocks (what a user's mypy sees of the examples).
typecheck: $(STAMP)
	$(VENV)/bin/mypy
	$(PY) -m tests.readme_blocks $(VENV)/readme-blocks > /dev/null
	$(VENV)/bin/mypy $(VENV)/readme-blocks

bench: $(STAMP)
	$(PY) benchmarks/bench_plan.py
	$(PY) benchmarks/bench_servo.py

## plan --keep-in-view over random scenes: how often the default leaves, success vs a brute force, time.
bench-inview: $(STAMP)
	$(PY) benchmarks/bench_inview.py

## vplan sweep throughput: linear/refined/servo cases per second, locally and on a 2-worker scheduler.
bench-sweep: $(STAMP)
	$(PY) benchmarks/bench_sweep.py

## Plans and servo runs under pixel noise: the README's table and docs/noise.png.
bench-scaling: $(STAMP)  # reconstruct's cost in N, linear and --refine (issue 9)
	$(PY) benchmarks/bench_scaling.py

bench-render: $(STAMP)  # render_tags against sampling every pixel (issue 9: huge tags)
	$(PY) benchmarks/bench_render.py

bench-noise: $(STAMP)
	$(PY) benchmarks/bench_noise.py --seeds 12 --servo-seeds 5 --plot docs/noise.png

## Accuracy studies (minutes): markers vs noise/blur, plans vs pixel noise, learning motions, centres.
bench-accuracy: $(STAMP)  # several minutes: each study says when it starts
	@echo "bench-accuracy 1/4: markers, photos, recording (bench_markers.py, bench_recording.py)" >&2
	$(PY) benchmarks/bench_markers.py
	$(PY) benchmarks/bench_markers.py --photos
	$(PY) benchmarks/bench_recording.py --decompose 6 --seed 1
	@echo "bench-accuracy 2/4: noise (benchmarks/bench_noise.py)" >&2
	$(PY) benchmarks/bench_noise.py
	@echo "bench-accuracy 3/4: learning motions (benchmarks/learning_motions.py)" >&2
	$(PY) benchmarks/learning_motions.py
	@echo "bench-accuracy 4/4: centres (benchmarks/compare_centres.py)" >&2
	$(PY) benchmarks/compare_centres.py

## The photometric tag fit (core/tag_fit.py) against the edge refinement on small blurred renders.
bench-pattern-fit: $(STAMP)
	$(PY) benchmarks/bench_pattern_fit.py --draws 120
	$(PY) benchmarks/bench_pattern_fit.py --draws 80 --cells 2 3 --blur 1.2 1.8

## A continuous recording (issue 8): the CLI chain, then where the residual comes from.
bench-recording: $(STAMP)  # about 3 minutes
	$(PY) benchmarks/bench_recording.py --decompose 6 --seed 1

bench-lens: $(STAMP)
	$(PY) benchmarks/bench_lens.py

bench-supersample: $(STAMP)  # centre error of noise-free tags per supersample
	$(PY) benchmarks/bench_supersample.py

clean:
	rm -rf $(VENV) $(OUT)
