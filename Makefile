# Developer and CI entry points. Everything installs into $(VENV) from the pinned files.
#   make test                       all tests, in two tiers (PYTEST_ARGS='-m "not slow"': options)
#   make test-fast                  the in-process tier: all but test/integration/ (JOBS=2 workers)
#   make run                        Fig 5 offline, then fig8 over ROS 2 in real time (out/)
#   make figures                    re-simulate the paper scenarios, refresh doc/*.png
#   make config                     regenerate config/plant.yaml from the parameter declarations
#   make soak                       30 min at 1 kHz, figures into RELIABILITY.md
#   make bench                      run bench/bench_*.py, refresh bench/RESULTS.md
#   make lock                       regenerate constraints.txt from a fresh temporary venv

PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.stamp
PYTEST_ARGS ?=

.PHONY: all venv run test test-fast lint config figures bench soak lock clean

all: test

$(STAMP): requirements.txt requirements-dev.txt constraints.txt setup.py setup.cfg package.xml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -c constraints.txt -r requirements-dev.txt
	$(VENV)/bin/pip install --no-deps -e .
	touch $@

venv: $(STAMP)

# The main job: the Fig 5 curves offline, then the whole closed loop over ROS 2 (fig8, real
# time, 60 s): plant, controller and reference as processes, recorded into out/run/.
# Localhost-only discovery and a domain of its own: no cross-talk with other runs or hosts.
RUN_DOMAIN ?= 42
run: $(STAMP)
	$(VENV)/bin/sim --scenario fig5 --out out/fig5
	rm -rf out/run/fig8_bag
	ROS_DOMAIN_ID=$(RUN_DOMAIN) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
		$(VENV)/bin/bringup --scenario fig8 --mode realtime --out out/run

# Two tiers: the in-process one (all but test/integration/) on JOBS pytest-xdist workers, each
# test file whole on one worker; then the multi-process tier (test/integration/: node processes
# over DDS, Dask clusters, a colcon build) alone, one test at a time, since its timing figures
# need the cores. `make test` runs both, `make test-fast` the first.
# pytest exits 5 when it collected no test: that is a failure here, loudly (for `make test`:
# when neither tier collected one). A test that hung in C code ends its run or its worker
# (test/hang_guard.py): the stacks are in out/test-hang*.log, shown here.
JOBS ?= 2
FAST_TIER := test --ignore=test/integration -m "not integration" \
	$(if $(filter 1,$(JOBS)),,-n $(JOBS) --dist loadfile --max-worker-restart 0)
PYTEST := $(VENV)/bin/python -m pytest
define tier_status
if [ $$status -eq 5 ]; then \
	echo 'ERROR: pytest collected no tests' >&2; exit 1; \
fi; \
if [ $$status -ne 0 ] && grep -qs 'most recent call first' out/test-hang*.log; then \
	echo "ERROR: a test hung; the stacks from out/test-hang*.log:" >&2; \
	cat out/test-hang*.log >&2; \
fi; \
exit $$status
endef
test-fast: $(STAMP)
	@rm -f out/test-hang*.log; status=0; \
	$(PYTEST) $(FAST_TIER) $(PYTEST_ARGS) || status=$$?; \
	$(tier_status)
test: $(STAMP)
	@rm -f out/test-hang*.log; fast=0; multi=0; \
	$(PYTEST) $(FAST_TIER) $(PYTEST_ARGS) || fast=$$?; \
	$(PYTEST) test/integration $(PYTEST_ARGS) || multi=$$?; \
	if [ $$fast -eq 5 ]; then status=$$multi; \
	elif [ $$multi -eq 5 ] || [ $$fast -ne 0 ]; then status=$$fast; \
	else status=$$multi; fi; \
	$(tier_status)

# mypy's settings (strict for the science core) are in pyproject.toml; its cache: .mypy_cache/
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/python -m mypy

# the README's figures: every paper scenario offline, its PNG copied to doc/
FIGURES := fig5 fig6 fig7 fig8 fig10
# the README's identification: a device with films and mass off the defaults
IDENTIFY_DEVICE := plant.films.C1=33000 plant.films.v2=1.2 plant.films.chi=1.1 plant.mass=0.06
figures: $(STAMP)
	@for s in $(FIGURES); do \
		rm -rf out/figures/$$s && $(VENV)/bin/sim --scenario $$s --out out/figures/$$s \
		&& cp out/figures/$$s/$$s.png doc/$$s.png || exit 1; \
	done
	rm -rf out/figures/identify
	$(VENV)/bin/sim --scenario identify_excitation --out out/figures/identify --no-csv \
		--no-plots $(foreach s,$(IDENTIFY_DEVICE),--set $(s))
	$(VENV)/bin/identify out/figures/identify/identify_excitation_bag --out out/figures/identify/id
	cp out/figures/identify/id/identify.png doc/identify.png

# benchmarks against same-run baselines (BENCH='offline recorder' picks some)
BENCH ?=
bench: $(STAMP)
	$(VENV)/bin/python bench/run.py $(BENCH)

# the reliability soak: nodes + recorder at 1 kHz for SOAK_MINUTES, stops by itself
SOAK_MINUTES ?= 30
soak: $(STAMP)
	$(VENV)/bin/python test/soak.py --minutes $(SOAK_MINUTES)

# config/*.yaml that mirror the parameter declarations (a test keeps them in sync)
config: $(STAMP)
	$(VENV)/bin/python -m deva_ros.config_files

lock:
	@tmp=$$(mktemp -d) && trap 'rm -rf "$$tmp"' EXIT && \
	$(PYTHON) -m venv "$$tmp/venv" && \
	"$$tmp/venv/bin/pip" install -r requirements-dev.txt && \
	{ \
		echo '# Full pip freeze of a fresh venv with requirements-dev.txt installed: pins the'; \
		echo '# transitive dependencies too. Do not edit by hand; regenerate with `make lock`.'; \
		"$$tmp/venv/bin/pip" freeze --all; \
	} > constraints.txt.tmp && \
	mv constraints.txt.tmp constraints.txt
	@echo 'constraints.txt regenerated'

clean:
	rm -rf $(VENV) out build install log .pytest_cache .ruff_cache .mypy_cache *.egg-info
	find . -path ./.git -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +
