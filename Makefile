PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install clean clean-packings paper-random paper-ordered paper-bevel small-random small-ordered small-bevel \
	paper-calibration calibration-support sweep-small-seeds paper-random-seeds terrain-demo paper-random-mesh small-random-mesh \
	small-rocks small-scans jointed-slope

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/dembox run scenarios/small_random.toml -o demo_small_random.h5 --overwrite
	$(BIN)/dembox info demo_small_random.h5
	$(call ANALYSE,demo_small_random.h5,demo_small_random,demo_small_random,demo)

# Run a scenario to its end, resumable: a complete output is left alone, an incomplete one
# (interrupted, killed, failed) is continued with --resume, a missing one is started.
# $(1): scenario file, $(2): output file.
define RUN_RESUMABLE
	@if [ -f $(2) ]; then \
	  status=$$($(BIN)/python -c "import sys; from dembox.store import read_run; r = read_run(sys.argv[1]); print(r.status); r.close()" $(2)) || exit 2; \
	  if [ "$$status" = complete ]; then echo "$(2): complete"; \
	  else echo "$(2): $$status, resuming"; $(BIN)/dembox run $(1) -o $(2) --resume; fi; \
	else $(BIN)/dembox run $(1) -o $(2); fi
	$(BIN)/dembox info $(2)
endef

# Analyse a run (docs/analysis.md): the NetCDF and the metrics table of the case in analysis/,
# then the figures of every case of its family analysed so far, side by side, in analysis/$(4)/.
# $(1): run file, $(2): case name, $(3): family glob (paper_*, small_*), $(4): figure directory.
define ANALYSE
	@mkdir -p analysis
	$(BIN)/dembox analyse $(1) -o analysis/$(2)_metrics.nc --quiet > analysis/$(2)_metrics.txt
	@cat analysis/$(2)_metrics.txt
	$(BIN)/dembox plot analysis/$(3)_metrics.nc -o analysis/$(4)
endef

paper-random: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/paper_random_40l.toml,paper_random_40l.h5)
	$(call ANALYSE,paper_random_40l.h5,paper_random_40l,paper_*,paper)

paper-ordered: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/paper_ordered_40l.toml,paper_ordered_40l.h5)
	$(call ANALYSE,paper_ordered_40l.h5,paper_ordered_40l,paper_*,paper)

paper-bevel: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/paper_ordered_bevel_40l.toml,paper_ordered_bevel_40l.h5)
	$(call ANALYSE,paper_ordered_bevel_40l.h5,paper_ordered_bevel_40l,paper_*,paper)

small-random: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/small_random.toml,small_random.h5)
	$(call ANALYSE,small_random.h5,small_random,small_*,small)

small-ordered: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/small_ordered.toml,small_ordered.h5)
	$(call ANALYSE,small_ordered.h5,small_ordered,small_*,small)

small-bevel: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/small_ordered_bevel.toml,small_ordered_bevel.h5)
	$(call ANALYSE,small_ordered_bevel.h5,small_ordered_bevel,small_*,small)

# The paper's random pour with its two plates as one triangulated surface (scenarios/paper_device_plates.obj,
# docs/terrain.md "The paper's device as a mesh"): long, as paper-random.
paper-random-mesh: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/paper_random_40l_mesh.toml,paper_random_40l_mesh.h5)
	$(call ANALYSE,paper_random_40l_mesh.h5,paper_random_40l_mesh,paper_*,paper)

small-random-mesh: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/small_random_mesh.toml,small_random_mesh.h5)
	$(call ANALYSE,small_random_mesh.h5,small_random_mesh,small_*,small)

# Real blocks (docs/shapes.md): the small random pour with a mixture of three random rocks of
# log-normal sizes instead of bricks, or with a folder of scans; a jointed rock mass (three joint sets cutting the paper's
# release box) released down the paper's slope.  Each resumable, then analysed, with a ParaView
# time series of the blocks as they are (rounded hulls) in analysis/<case>_vtk/.
small-rocks: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/small_rocks.toml,small_rocks.h5)
	$(call ANALYSE,small_rocks.h5,small_rocks,small_rocks,small_rocks)
	$(BIN)/dembox export small_rocks.h5 --vtk analysis/small_rocks_vtk --every 10 --quiet

# The same pour with a folder of scanned blocks (scenarios/scans/*.stl, scripts/make_scans.py).
small-scans: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/small_scans.toml,small_scans.h5)
	$(call ANALYSE,small_scans.h5,small_scans,small_scans,small_scans)
	$(BIN)/dembox export small_scans.h5 --vtk analysis/small_scans_vtk --every 10 --quiet

jointed-slope: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/jointed_slope.toml,jointed_slope.h5)
	$(call ANALYSE,jointed_slope.h5,jointed_slope,jointed_slope,jointed_slope)
	$(BIN)/dembox export jointed_slope.h5 --vtk analysis/jointed_slope_vtk --every 10 --quiet

# The valley example (docs/terrain.md): 300 rock blocks down a 35 degree gully onto its fan, on the
# raster of scenarios/terrain/ (scripts/make_valley.py writes it); resumable; then the deposit's metrics,
# figures and a ParaView time series (.pvd) in analysis/terrain/.  One Numba thread unless
# TERRAIN_THREADS says otherwise: on a shared 2-core host, two threads run up to 100 times slower
# whenever another process holds a core (docs/terrain.md, "Known limitations").
TERRAIN_THREADS ?= 1
TERRAIN := analysis/terrain
terrain-demo: export NUMBA_NUM_THREADS = $(TERRAIN_THREADS)
terrain-demo: $(STAMP)
	$(call RUN_RESUMABLE,scenarios/terrain/valley.toml,valley.h5)
	@mkdir -p $(TERRAIN)
# the analysis maps the deposit onto the ground: the thickness raster in the valley's own
# georeference ($(TERRAIN)/valley_metrics_thickness.tif and .asc, for QGIS over valley.tif)
	$(BIN)/dembox analyse valley.h5 -o $(TERRAIN)/valley_metrics.nc --quiet > $(TERRAIN)/valley_metrics.txt
	@cat $(TERRAIN)/valley_metrics.txt
	$(BIN)/dembox plot $(TERRAIN)/valley_metrics.nc -o $(TERRAIN)
	$(BIN)/dembox export valley.h5 --vtk $(TERRAIN)/vtk --every 10 --quiet

# Calibration (docs/calibration.md): synthetic films of the six launches of scenarios/calibration/
# (Table 1 laws, noise 0.3 mm), identified, then calibrated per contact type; the recovered table
# beside the true one. Everything in calibration/; completed simulations are cached there.
CAL := calibration
SUPPORT_LAUNCHES := support_1 support_2 support_3 support_4
BRICK_LAUNCHES := brick_1 brick_2
define FILM_AND_IDENTIFY
	$(BIN)/dembox synth-impact scenarios/calibration/$(1).toml -o $(CAL)/$(1).csv --seed $(2) --overwrite
	$(BIN)/dembox identify $(CAL)/$(1).csv -o $(CAL)/$(1).impact.toml --figures $(CAL)/figures
endef

calibration-support: $(STAMP)
	@mkdir -p $(CAL)
	$(call FILM_AND_IDENTIFY,support_1,11)
	$(call FILM_AND_IDENTIFY,support_2,12)
	$(call FILM_AND_IDENTIFY,support_3,13)
	$(call FILM_AND_IDENTIFY,support_4,14)
	$(BIN)/dembox calibrate scenarios/calibration/brick_support.calibration.toml
	$(BIN)/python scripts/calibration_table.py $(CAL)/brick_support.nc

paper-calibration: calibration-support
	$(call FILM_AND_IDENTIFY,brick_1,21)
	$(call FILM_AND_IDENTIFY,brick_2,22)
	$(BIN)/dembox calibrate scenarios/calibration/brick_brick.calibration.toml
	$(BIN)/python scripts/calibration_table.py $(CAL)/brick_support.nc $(CAL)/brick_brick.nc

# A seed ensemble of the small random pour (docs/calibration.md, dembox sweep): long.
sweep-small-seeds: $(STAMP)
	@mkdir -p sweeps
	$(BIN)/dembox sweep scenarios/sweeps/small_random_seeds.toml

# The random 40 l case over packing seeds 1-3 (docs/analysis.md, "The seed's share"): three
# runs of about an hour each, two at a time; run it again to go on after an interruption.
paper-random-seeds: $(STAMP)
	@mkdir -p sweeps
	$(BIN)/dembox sweep scenarios/sweeps/paper_random_seeds.toml --workers 2 --threads 1

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

clean:
	rm -rf $(VENV) *.h5 .pytest_cache analysis calibration sweeps

# saved packings (stage save_state files) of the scenarios above
clean-packings:
	rm -rf packings

# Error against run time (docs/accuracy.md): `dembox study dt|kn` on scenarios/accuracy/, one worker
# (timings comparable only so), one Numba thread a run; NetCDF and PNG in accuracy/, completed runs
# cached there (a rerun computes nothing; a cached run keeps the times of its first computation).
ACC := accuracy
# single bodies cost next to nothing a run: many fractions, to see the error's oscillation with dt
ACC_FRACTIONS := 0.01,0.015,0.02,0.03,0.05,0.07,0.1,0.15,0.2,0.25,0.3,0.4,0.5
.PHONY: accuracy-impact accuracy-trajectory accuracy-avalanche accuracy-kn stability-map

accuracy-impact: $(STAMP)
	@mkdir -p $(ACC)
	$(BIN)/dembox study dt scenarios/accuracy/impact_sphere.toml --dt-fraction $(ACC_FRACTIONS) -o $(ACC)/impact_sphere_dt.nc
	$(BIN)/dembox study dt scenarios/accuracy/impact_brick.toml --dt-fraction $(ACC_FRACTIONS) -o $(ACC)/impact_brick_dt.nc

accuracy-trajectory: $(STAMP)
	@mkdir -p $(ACC)
	$(BIN)/dembox study dt scenarios/accuracy/brick_oblique.toml --dt-fraction 0.005,$(ACC_FRACTIONS) -o $(ACC)/brick_oblique_dt.nc

# the small avalanche at 5 dt, and 5 packing seeds at dt_safety 0.25, 0.5 and 0.05 (the runs are shared)
ACC_AVALANCHE := $(BIN)/dembox study dt scenarios/accuracy/avalanche.toml --dt-fraction 0.02,0.05,0.1,0.25,0.5 \
	  --seeds 1,2,3,4,5 --runs $(ACC)/avalanche_dt_runs
accuracy-avalanche: $(STAMP)
	@mkdir -p $(ACC)
	$(ACC_AVALANCHE) --seeds-at 0.25 -o $(ACC)/avalanche_dt.nc
	$(ACC_AVALANCHE) --seeds-at 0.5 -o $(ACC)/avalanche_dt_seeds_at_0.5.nc
	$(ACC_AVALANCHE) --seeds-at 0.05 -o $(ACC)/avalanche_dt_seeds_at_0.05.nc

# kn from 1e4 to 1e7 (dt = "auto" follows kn): the sphere's restitution, the avalanche's deposit with
# 5 packing seeds at each kn (1e5: Table 1)
ACC_KN := $(BIN)/dembox study kn scenarios/accuracy/avalanche.toml --kn 1e4,1e5,1e6,1e7 --seeds 1,2,3,4,5 \
	  --runs $(ACC)/avalanche_kn_runs
accuracy-kn: $(STAMP)
	@mkdir -p $(ACC)
	$(BIN)/dembox study kn scenarios/accuracy/impact_sphere.toml --kn 1e4,1e5,1e6,1e7 -o $(ACC)/impact_sphere_kn.nc
	$(ACC_KN) --seeds-at 1e5 -o $(ACC)/avalanche_kn.nc
	$(ACC_KN) --seeds-at 1e4 -o $(ACC)/avalanche_kn_seeds_at_1e4.nc
	$(ACC_KN) --seeds-at 1e6 -o $(ACC)/avalanche_kn_seeds_at_1e6.nc
	$(ACC_KN) --seeds-at 1e7 -o $(ACC)/avalanche_kn_seeds_at_1e7.nc

# Stability map (docs/stability.md): kn 1e4-1e9 x dt/dt_crit 0.01-5 on a brick drop and a resting
# pile of 200 bricks; NetCDF and tables in stability/ (about 15 min on one core)
stability-map: $(STAMP)
	NUMBA_NUM_THREADS=1 $(BIN)/python scripts/stability_map.py --case drop pile
