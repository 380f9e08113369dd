# Every target builds its own virtual environment, so a fresh machine needs only
# python3 (>= 3.11) and make.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed

.PHONY: demo test lint bench fuzz clean

$(STAMP): pyproject.toml
	@echo "== setting up $(VENV) (the first time takes a minute or so)"
	$(PYTHON) -m venv $(VENV)
	@echo "== upgrading pip"
	$(BIN)/pip install --quiet --upgrade pip
	@echo "== installing vsd with its test and report extras (numpy, scipy, matplotlib ...)"
	$(BIN)/pip install --quiet -e '.[test,report]'
	@# an independent RSI robot emulator to test against; its test is skipped without it
	@echo "== installing the rsipi robot emulator (optional)"
	$(BIN)/pip install --quiet 'rsipi==0.3.0' || echo "rsipi could not be installed"
	touch $(STAMP)
	@echo "== $(VENV) is ready"

## demo: the main job on the built-in simulated cell (train, identify, correct)
demo: $(STAMP)
	$(BIN)/vsd simulate

## test: lint and the whole test suite
test: $(STAMP) lint
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	@# strictly (pydantic's plugin): the typed configuration, the daemon, the driver base, the
	@# robot-link drivers and the GigE camera driver (optoncdt and gocator are not in the list yet)
	$(BIN)/mypy --strict vsd/config vsd/daemon drivers/__init__.py drivers/sensor.py drivers/serial_port.py drivers/kuka_rsi drivers/serial3964 drivers/gige

## bench: one table of figure, goal, ours, baseline, ratio (identification, hysteresis, profile, start-up, idle daemon)
bench: $(STAMP)
	$(BIN)/python -m benchmarks.table

## fuzz: every fuzz target for FUZZ_SECONDS each (default 300), one after the other;
## new inputs and crashes in $(FUZZ_WORK)/<target>/; FUZZ_TARGETS picks some (docs/fuzzing.md)
FUZZ_SECONDS ?= 300
FUZZ_WORK    ?= .fuzz
FUZZ_TARGETS ?=
fuzz: $(STAMP)
	$(BIN)/python -m tests.fuzz.campaign --seconds $(FUZZ_SECONDS) --work $(FUZZ_WORK) $(FUZZ_TARGETS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
