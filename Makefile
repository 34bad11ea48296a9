PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install clean clean-packings paper-random paper-ordered paper-bevel small-random small-ordered small-bevel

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

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

clean:
	rm -rf $(VENV) *.h5 .pytest_cache analysis

# saved packings (stage save_state files) of the scenarios above
clean-packings:
	rm -rf packings
