# visnav: two-command Quick start. `make demo` and `make test` each set up .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench evaluate lint lock clean chromium

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/visnav demo --out runs/demo --overwrite

# The console's browser tests drive Debian's chromium through Playwright (its own browser download cannot
# work here): installed as root where it is missing, else a clear message.
chromium:
	@if [ -x /usr/bin/chromium ]; then :; \
	elif [ "$$(id -u)" = "0" ]; then \
	  echo "installing Debian's chromium for the console's browser tests"; \
	  (apt-get install -y -q chromium || (apt-get update -q && apt-get install -y -q chromium)) >/dev/null; \
	else \
	  echo "make: /usr/bin/chromium is missing: run 'sudo apt-get install -y chromium' (the console tests need it)"; \
	  exit 1; \
	fi

test: $(STAMP) chromium
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest -q

# `make bench`: the speed benchmarks (minutes); `make evaluate`: the accuracy evaluations (an hour or more).
bench: $(STAMP)
	$(BIN)/python benchmarks/ekf_update.py
	$(BIN)/python benchmarks/load_mrclam.py
	$(BIN)/python benchmarks/recognition.py
	$(BIN)/python benchmarks/slam_realtime.py
	$(BIN)/python benchmarks/occupancy_grid.py
	$(BIN)/python benchmarks/stereo.py
	$(BIN)/python benchmarks/vanishing_points.py
	$(BIN)/python benchmarks/localize_pipeline.py
	$(BIN)/python benchmarks/attention_step.py
	$(BIN)/python benchmarks/runner.py

evaluate: $(STAMP)
	$(BIN)/python benchmarks/mrclam_tune.py --workers 2
	$(BIN)/python benchmarks/slam_smoother_mrclam.py --estimators smoother,ekf-inverse-depth,gtsam --workers 2
	$(BIN)/python benchmarks/slam_smoother_cost.py --skip-room --robots 1,2,3,4,5 --dataset1
	$(BIN)/python benchmarks/slam_consistency.py --runs 50 --workers 2
	for s in 0 100 101 102; do $(BIN)/python benchmarks/slam_realtime.py --seed $$s || exit 1; done
	for f in intel aces freiburg-079; do $(BIN)/visnav grid --carmen $${VISNAV_DATA:-../shared/datasets}/carmen_logs/$$f-corrected.log.gz --out runs/grid-$$f --overwrite || exit 1; done
	$(BIN)/python benchmarks/localize_montecarlo.py --runs 50 --jobs 2
	for c in karlsruhe_kitti_2011_09_26_drive_0005 milan_bicocca singapore_nus_kentridge; do $(BIN)/python benchmarks/global_start_replay.py --map $${VISNAV_DATA:-../shared/datasets}/osm/$$c.osm --seed 1 --starts 50 --jobs 2 --quiet --pf '{}' && $(BIN)/python benchmarks/global_start_replay.py --map $${VISNAV_DATA:-../shared/datasets}/osm/$$c.osm --seed 1 --starts 50 --jobs 2 --quiet --pf '{"street_off_share": null, "sky_miss_share": null}' --ekf '{"corner_max_position_std_m": null}' || exit 1; done
	$(BIN)/visnav teach elevator --trials 50 --seed 7 --jobs 2 --out runs/teach-trials-seed7 --overwrite
	$(BIN)/python benchmarks/detection.py --split valid --skip-voc --skip-sim
	$(BIN)/visnav attend eval --task all --seed 0 --seeds 6 --runs 20 --workers 2 --methods select,select@0.8,select@1,all,single,random,greedy,logreg --out runs/attend-eval --overwrite
	$(BIN)/visnav attend eval --task all --seed 100 --seeds 4 --runs 20 --workers 2 --methods select,select@0.8,select@1,all,single,random,greedy,logreg --out runs/attend-tune --overwrite
	$(BIN)/python benchmarks/attention_tables.py --tune runs/attend-tune/metrics.json --test runs/attend-eval/metrics.json --test-seeds 3,4,5
	$(BIN)/python benchmarks/attention_sklearn.py
	$(BIN)/python benchmarks/recognition_user_photos.py

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy src

lock: $(STAMP)
	$(BIN)/python -m pip freeze --exclude-editable > constraints.txt

clean:
	rm -rf $(VENV) runs .pytest_cache
