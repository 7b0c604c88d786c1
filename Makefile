# Skeleton Fusion — every set-up step lives here, so a fresh machine needs only
#   make demo    (the main job on a generated sample take)
#   make test    (core tests + Blender tests on Blender 5.0 and 4.2 LTS)
# `make test BLENDER=4.2` runs the Blender suite on one version only.

PYTHON  ?= python3
BLENDER ?= 5.0 4.2
# The version used for core tests, the demo, benchmarks and building the extension.
MAIN    := 5.0
BPY_5.0 := bpy==5.0.1
BPY_4.2 := bpy==4.2.*

venv_py = .venv/$(1)/bin/python
VPY     := $(call venv_py,$(MAIN))

.PHONY: test test-core test-blender venv extension wheels demo bench bench-robust fuzz clean

.venv/%/.ready: requirements/dev.txt Makefile
	@echo "== setting up .venv/$* (bpy $(BPY_$*))"
	$(PYTHON) -m venv .venv/$*
	.venv/$*/bin/python -m pip install -q --disable-pip-version-check \
	    "$(BPY_$*)" -r requirements/dev.txt
	@touch $@

venv: $(foreach v,$(sort $(BLENDER) $(MAIN)),.venv/$(v)/.ready)

test: test-core test-blender

test-core: .venv/$(MAIN)/.ready
	$(VPY) -m tools.check_layers
	$(VPY) -m tools.check_functions
	$(VPY) -m pytest tests/core -q

test-blender: $(foreach v,$(BLENDER),.venv/$(v)/.ready) extension
	@set -e; for v in $(BLENDER); do \
	    echo "== Blender tests on bpy $$v"; \
	    .venv/$$v/bin/python -m pytest tests/blender -q; \
	done

# Downloads the pinned wheels (never committed) and builds + validates dist/*.zip with
# Blender's own extension builder.
wheels: .venv/$(MAIN)/.ready
	$(VPY) tools/fetch_wheels.py

extension: wheels
	$(VPY) tools/build_extension.py

demo: .venv/$(MAIN)/.ready extension
	$(VPY) tools/demo.py

bench: .venv/$(MAIN)/.ready
	$(VPY) bench/run_all.py

# the robust method's table alone (method x take, held-out split; docs/accuracy.md)
bench-robust: .venv/$(MAIN)/.ready
	$(VPY) bench/bench_robust.py

# Mutational fuzzing of every reader and of fuse end to end (not part of make test):
# FUZZ_N inputs per reader (default 10000), summary and reproducers in fuzz_out/.
fuzz: .venv/$(MAIN)/.ready
	$(VPY) tools/fuzz.py

clean:
	rm -rf dist wheels demo/out bench/results fuzz_out .pytest_cache
