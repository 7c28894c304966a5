# Set-up and everyday commands. A fresh machine needs only `make paper` or `make test`: the
# first run creates .venv from the locked requirements and builds the Rust extension.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: paper test build bench chromium docs

$(BIN)/activate: requirements.lock
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r requirements.lock
	touch $(BIN)/activate

build: $(BIN)/activate
	VIRTUAL_ENV=$(CURDIR)/$(VENV) PATH=$(CURDIR)/$(BIN):$$PATH $(BIN)/maturin develop --release --quiet

# The main job: the paper's experiments on simulated car and flight runs (tables, figures, report).
paper: build
	$(BIN)/python -m mpo_ahrs.cli paper --out $(OUT)/paper

# Headless Chromium for the report's rendering test (Debian's package; needs root or sudo).
chromium:
	command -v chromium >/dev/null || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null)

# Every test: the Rust core's (and its firmware builds: no std and no allocator, in double and
# single precision, and the gain design without std), the C library's with std (the C example
# runs on the ones without std, f64 and f32, in tests/test_ffi.py) and the Python package's.
test: build chromium
	cargo build --release -p mpo-ahrs-core --no-default-features
	cargo build --release -p mpo-ahrs-core --no-default-features --features f32
	cargo build --release -p mpo-ahrs-core --no-default-features --features design
	cargo build --release -p mpo-ahrs-ffi --features std
	cargo test --release -p mpo-ahrs-core
	$(BIN)/python -m pytest -q

# The documentation site (docs/, mkdocs.yml) into out/site, every warning an error.
docs: build
	$(BIN)/mkdocs build --strict --site-dir $(OUT)/site

bench: build
	cargo bench -p mpo-ahrs-core
	$(BIN)/python -m mpo_ahrs.cli bench speed
