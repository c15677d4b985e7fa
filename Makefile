# flexarm-hil. `make run`: set up, build the FMU if missing or stale, run the
# paper's scenarios. `make test`: set up, build, run every test.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FMU_SRC := $(wildcard plant_fmu/c/*.c plant_fmu/c/*.h) plant_fmu/variables.py plant_fmu/build.py plant_fmu/reference.py
FMUS := build/flexarm_fmi2.fmu build/flexarm_fmi3.fmu

.PHONY: setup fmu run test bench validate clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

setup: $(STAMP)

$(FMUS) &: $(FMU_SRC) $(STAMP)
	$(BIN)/python -m plant_fmu.build --out build

fmu: $(FMUS)

validate: fmu
	$(BIN)/python -m fmpy validate build/flexarm_fmi2.fmu
	$(BIN)/python -m fmpy validate build/flexarm_fmi3.fmu

run: fmu
	$(BIN)/hil design --margins
	$(BIN)/hil scenario all --out runs

test: fmu
	$(BIN)/python -m pytest -q -ra

bench: fmu
	$(BIN)/python bench/bench_plant.py

clean:
	rm -rf build runs .pytest_cache
