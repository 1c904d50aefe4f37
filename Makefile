# One entry point for set-up, demo, tests, lint and benchmarks. Every target creates or
# updates .venv itself, so on a fresh machine `make demo` or `make test` alone is enough.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
export PYTHONDONTWRITEBYTECODE :=

.PHONY: venv system-deps demo test test-docker test-vcan chaos lint bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Debian packages the tests need: Mesa's software Vulkan (lavapipe) for headless Rerun
# screenshots. Installed when running as root (CI, rigs); otherwise a note is printed.
VULKAN_ICD := $(wildcard /usr/share/vulkan/icd.d/lvp_icd*.json)
system-deps:
ifeq ($(VULKAN_ICD),)
	@if [ "$$(id -u)" = 0 ]; then \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -q mesa-vulkan-drivers libvulkan1 >/dev/null \
	  || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q mesa-vulkan-drivers libvulkan1 >/dev/null; }; \
	else echo "note: headless dashboard screenshots need: apt-get install mesa-vulkan-drivers libvulkan1"; fi
endif

demo: venv
	$(BIN)/hil demo

# Under CI (CI=true) the container lane and the vcan lane run too and must not skip. The
# last lines say which lanes ran and which were skipped, and why.
test: venv system-deps
	$(BIN)/python -m pytest
	@$(MAKE) --no-print-directory chaos CHAOS_S=60 CHAOS_OUT=out/chaos-lane
	@if [ "$$CI" = "true" ]; then $(MAKE) --no-print-directory test-docker; fi
	@if [ "$$CI" = "true" ]; then $(MAKE) --no-print-directory test-vcan; fi
	@echo "lanes: pytest ran (skipped tests, if any, are listed above with their reasons)"
	@if [ "$$CI" = "true" ]; then echo "lanes: container lane ran (make test-docker)"; \
	  else echo "lanes: container lane skipped: CI is not true (run it with make test-docker)"; fi
	@if [ "$$CI" = "true" ]; then echo "lanes: vcan lane ran (make test-vcan)"; \
	  else echo "lanes: vcan lane skipped: CI is not true (run it with make test-vcan)"; fi

# Gateway, emulator, recorder and candump as separate processes on a real vcan0: natively
# where the kernel has vcan, else in a small qemu VM (as root), else skipped with the
# reason -- never under CI=true (docs/VCAN.md).
test-vcan: venv
	bash tests/hil/run_lane.sh

# Build the image with podman from a debootstrapped base, run `hil demo` inside, check the
# .rrd; lint the Dockerfile and validate compose (docker/README.md).
test-docker: venv
	bash docker/test_docker.sh

# Chaos run (docs/FAULTS.md "Chaos run"): recorder, gateway and emulator in real time on
# udp_multicast while a seeded scheduler injects every fault kind at least once (kills and
# restarts, SIGTERM, link flaps, floods, a full log disk, poisoned zenoh samples); prints the
# seed and a table of faults and reactions; exits 1 on any violation. Replay a run with
# `make chaos CHAOS_SEED=N CHAOS_S=S`. `make test` runs the 60 s form.
CHAOS_S ?= 300
CHAOS_SEED ?=
CHAOS_OUT ?= out/chaos
chaos: venv
	$(BIN)/python tests/hil/chaos_run.py $(CHAOS_OUT) --duration-s $(CHAOS_S) $(if $(CHAOS_SEED),--seed $(CHAOS_SEED))

# ruff and mypy over the whole tree, configured in pyproject.toml (also .pre-commit-config.yaml)
lint: venv
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: venv
	$(BIN)/python -m benchmarks.run

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
