# teleop: two commands on a fresh machine.
#   make demo   runs the main job: plant, link, operator and viewer as four processes over
#               Zenoh (paper-under, realtime); recording, time series, metrics under recordings/
#   make test   runs the whole test suite
# Also: make experiments (the paper's three experiments in one process, with figures).
# Both create .venv from the repo's own files (pyproject.toml + requirements.lock) first.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= recordings

.PHONY: demo test experiments kernel lint clean

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c requirements.lock -e '.[dev,kernel]'
	# Byte-compile the repo's packages as pip does an installed one's: each process then skips
	# compiling them (~0.1 s of CPU apiece where PYTHONDONTWRITEBYTECODE keeps Python from caching).
	$(BIN)/python -m compileall -q teleop plant_server operator link viewer
	touch $(STAMP)

# The compiled RK4 loop, built once per source (a no-op when built); where it cannot be built
# (no C++ compiler), one line says why and the NumPy loop runs instead.
kernel: $(STAMP)
	-$(BIN)/python -m teleop.control.kernel build

demo: kernel
	$(BIN)/teleop demo --out $(OUT)

experiments: kernel
	$(BIN)/teleop experiment paper-under --out $(OUT)
	$(BIN)/teleop experiment paper-over --out $(OUT)
	$(BIN)/teleop experiment paper-fixed --out $(OUT)

test: kernel
	$(BIN)/python -m pytest -q -n 3 --dist worksteal --durations=15

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
