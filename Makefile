# fluctlb: one command per task, the same locally and in CI.
#   make run    build (release), set up .venv, run the flagship example (tracers + VACF plot)
#   make test   build, then every test and the lint checks
#   make bench  MLUPS table against the measured copy-bandwidth bound
#   make lint   rustfmt, clippy and rustdoc (warnings are errors), ruff on the Python

CARGO ?= cargo
BIN   := target/release/fluctlb
VENV  := .venv
PY    := $(VENV)/bin/python

.PHONY: all build run run-fluid test test-rust test-long python test-python lint smoke bench clean

all: build

build:
	$(CARGO) build --release --locked

# The Python environment of the set-up (pinned in requirements.txt).
$(VENV)/.installed: requirements.txt
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements.txt
	touch $@

run: build $(VENV)/.installed
	$(BIN) run examples/tracers.toml --out out/flagship
	$(PY) examples/plot_vacf.py out/flagship

# The fluid-only demo: thermalise, relax a shear wave, compare kT and viscosity.
run-fluid: build
	$(BIN) run examples/fluid_demo.toml --out out/demo

test: build $(VENV)/.installed test-rust python test-python lint smoke

# The Python package: fluctlb._native built by maturin (release) and installed editable into .venv.
python: $(VENV)/.installed
	VIRTUAL_ENV=$(abspath $(VENV)) $(VENV)/bin/maturin develop --release --locked --quiet

test-python: python build
	$(VENV)/bin/python -m pytest -q tests/python

# The flagship pipeline in seconds: CLI with particles, vacf.csv, the plot.
smoke: build $(VENV)/.installed
	$(BIN) run examples/tracers_smoke.toml --out out/smoke --quiet
	$(PY) examples/plot_vacf.py out/smoke
	test -s out/smoke/vacf.png

test-rust:
	$(CARGO) test --release --locked

# Long statistical runs (marked #[ignore] in the test sources).
test-long: build
	$(CARGO) test --release --locked -- --ignored

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check examples python tests/python
	$(VENV)/bin/ruff format --check examples python tests/python
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --release --locked --all-targets -- -D warnings
	$(CARGO) clippy --release --locked --lib --features python -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --release --locked --no-deps

bench: build
	$(BIN) bench --size 32 --size 64 --size 128 --threads 1 --threads 2

clean:
	$(CARGO) clean
	rm -rf out $(VENV)
