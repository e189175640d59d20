# circumspect: one entry point for setting up, testing and running everything.
#
#   make demo   system packages, .venv, wheel, training package, then the small experiment
#   make test   the same setup, then every Rust and Python test
#
# Every target installs only what is missing and can be re-run.

SHELL := /bin/bash
.DEFAULT_GOAL := help

VENV    ?= .venv
PY      := $(VENV)/bin/python
PIP     := $(VENV)/bin/pip
SUDO    := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
# qemu-user: the tests train on an emulated Intel CPU too, to check that a seed gives the same
# numbers on another CPU.
SYSPKGS := mesa-vulkan-drivers libvulkan1 libegl1 libgl1-mesa-dri libegl-mesa0 qemu-user
CARGO   ?= cargo
RESULTS ?= results
# .venv is 6 GiB once torch is in; pip needs a little more while it installs.
VENV_DISK_GIB ?= 7
# Mesa's EGL probe complains on stderr when there is no runtime dir (headless machines, CI).
export XDG_RUNTIME_DIR ?= /tmp/xdg-runtime-$(shell id -u)
$(shell mkdir -p -m 0700 $(XDG_RUNTIME_DIR))

RUST_SOURCES := Cargo.toml Cargo.lock $(shell find crates src -name '*.rs' -o -name Cargo.toml 2>/dev/null)
PY_SOURCES   := pyproject.toml $(shell find python/circumspect -type f 2>/dev/null)
TRAIN_SOURCES := $(shell find python/train -type f -name '*.py' -o -name pyproject.toml 2>/dev/null)

.PHONY: help demo experiment test sysdeps venv wheel train-pkg cli rust-test py-test stubtest lint \
        bench bench-python clean

help:
	@echo "make demo    set everything up and run the small end-to-end experiment (about 9-14 min after setup on a 2-core VM; slower VMs take longer)"
	@echo "make experiment  the longer run: 3 training seeds per setup (about 54-70 min on a 2-core VM)"
	@echo "make test    set everything up and run every test"
	@echo "make bench   Rust benches (settle, render, assignment, step)"
	@echo "make bench-python  the Python-side benchmark script"

# --- system packages --------------------------------------------------------------------
sysdeps: .stamps/sysdeps
.stamps/sysdeps: Makefile
	@mkdir -p .stamps
	@missing=$$(for p in $(SYSPKGS); do dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages: $$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi
	@touch $@

# --- Python environment -----------------------------------------------------------------
venv: .stamps/venv
.stamps/venv: requirements-dev.txt
	@mkdir -p .stamps
	@[ -x $(PY) ] || python3 -m venv $(VENV)
	@$(PY) -c 'import torch' 2>/dev/null || { \
	  free=$$(df -Pk $(VENV) | awk 'NR==2{print int($$4/1048576)}'); \
	  if [ "$$free" -lt $(VENV_DISK_GIB) ]; then \
	    echo "error: $$free GiB free where $(VENV) lives; the Python packages (torch from PyPI brings its CUDA libraries) need about $(VENV_DISK_GIB) GiB, and a fresh 'make test' about 9 GiB in all. Free some space and run make again." >&2; \
	    exit 1; \
	  fi; }
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -r requirements-dev.txt
	@touch $@

# The wheel, built with maturin (release) and installed into .venv. It shares target/release
# with the Rust tests' build (RUST_TESTS below): crates/workspace-hack gives both the same
# features, so after that build maturin compiles only pyo3, numpy and pybind.
wheel: .stamps/wheel
.stamps/wheel: .stamps/venv $(RUST_SOURCES) $(PY_SOURCES)
	rm -rf target/wheels
	$(VENV)/bin/maturin build --release --quiet -o target/wheels
	$(PIP) install -q --no-deps --force-reinstall target/wheels/*.whl
	@touch $@

train-pkg: .stamps/train
.stamps/train: .stamps/wheel $(TRAIN_SOURCES)
	$(PIP) install -q --no-deps -e python/train
	@touch $@

# The `circumspect` CLI (release), which the dataset, bad-input and kill/resume tests and
# the demo run. It comes from the same cargo invocation as the Rust tests (`cargo test
# --no-run` builds the binary for the integration tests, into target/release/), so tests
# and CLI share one compilation of the crate graph: `cargo build --bin` would resolve other
# features (no dev-dependencies) and compile much of it again.
RUST_TESTS := $(CARGO) test --release --workspace --exclude circumspect-pybind
cli: .stamps/cli
.stamps/cli: .stamps/sysdeps $(RUST_SOURCES)
	@mkdir -p .stamps
	$(RUST_TESTS) --no-run
	@test -x target/release/circumspect
	@touch $@

# --- tests ------------------------------------------------------------------------------
test: sysdeps venv
	$(MAKE) rust-test
	$(MAKE) py-test

rust-test: sysdeps
	$(RUST_TESTS)

py-test: .stamps/train .stamps/cli
	$(PY) -m pytest -q tests/python
	$(MAKE) stubtest

stubtest: .stamps/wheel
	cd /tmp && $(abspath $(PY)) -m mypy.stubtest circumspect._core --allowlist $(abspath python/stubtest-allowlist.txt)

lint: venv
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests benches scripts

# --- the experiment ---------------------------------------------------------------------
demo: sysdeps venv
	$(MAKE) .stamps/train .stamps/cli
	./target/release/circumspect info
	./target/release/circumspect render --setup occluder --seed 0 --index 0 --out $(RESULTS)/contact-sheets/occluder
	./target/release/circumspect render --setup plain --seed 0 --index 0 --out $(RESULTS)/contact-sheets/plain
	$(VENV)/bin/circumspect-demo --out $(RESULTS)

# 3 training seeds per setup, 2,048 test episodes per policy and setup, hierarchical bootstrap.
experiment: sysdeps venv
	$(MAKE) .stamps/train
	$(VENV)/bin/circumspect-experiment --out $(RESULTS)/experiment

# --- benchmarks -------------------------------------------------------------------------
bench: sysdeps
	$(CARGO) bench --bench settle --bench render --bench assignment --bench step

bench-python: .stamps/wheel
	$(PY) benches/python_bench.py

clean:
	rm -rf .stamps target/wheels $(RESULTS)

# --- reliability (docs/reliability.md) --------------------------------------------------
FUZZ_SECONDS ?= 60
.PHONY: fuzz kill-test

# Every cargo-fuzz target for FUZZ_SECONDS seconds each: make fuzz FUZZ_SECONDS=600
fuzz:
	FUZZ_SECONDS=$(FUZZ_SECONDS) CARGO=$(CARGO) scripts/fuzz.sh

# SIGKILL a training run and a dataset dump at seeded random points, resume, compare.
kill-test: sysdeps .stamps/train .stamps/cli
	$(PY) scripts/kill_resume.py --require-dump
