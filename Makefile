# Skeleton Fusion — every set-up step lives here, so a fresh machine needs only
#   make demo    (the main job on a generated sample take)
#   make test    (core tests on numpy 1 and 2, Blender tests on Blender 4.2 LTS, 4.5 LTS, 5.3)
# `make test BLENDER=4.2` runs the Blender suite on one version only.

PYTHON  ?= python3
# Every supported Blender: the oldest LTS (blender_version_min), the current LTS, the newest.
BLENDER ?= 4.2 4.5 5.3
# The version used for core tests, the demo, benchmarks and building the extension: the
# current LTS (what most users run).
MAIN    := 4.5
BPY_4.2 := bpy==4.2.*
BPY_4.5 := bpy==4.5.*
BPY_5.3 := bpy==5.3.*
BPY_5.0 := bpy==5.0.1
# The Python each bpy wheel is built for, and the test requirements for that Python
# (Blender 5.x bundles numpy 2, 4.x numpy 1).
PYV_4.2 := 3.11
PYV_4.5 := 3.11
PYV_5.0 := 3.11
PYV_5.3 := 3.13
REQ_3.11 := requirements/dev.txt
REQ_3.13 := requirements/dev-py313.txt

# pythonX.Y: PYTHON_X.Y when set, else pyenv's build of that version (its binary directly, so
# neither the shims nor PYENV_VERSION are needed), else pythonX.Y on the PATH.
py_for = $(or $(PYTHON_$(1)),$(lastword $(sort $(wildcard $(HOME)/.pyenv/versions/$(1).*/bin/python$(1)))),python$(1))

venv_py = .venv/$(1)/bin/python
VPY     := $(call venv_py,$(MAIN))

.PHONY: test test-core test-core-numpy2 test-blender venv extension wheels demo bench bench-robust bench-stress fuzz clean

.SECONDEXPANSION:
# Depends on its requirements file only (not the Makefile: an edit here must not rebuild the
# shared venvs).
.venv/%/.ready: $$(REQ_$$(PYV_$$*))
	@test -n "$(BPY_$*)" || { echo "no bpy pin for Blender $* (BPY_$* in the Makefile)"; exit 2; }
	@echo "== setting up .venv/$* (bpy $(BPY_$*), Python $(PYV_$*))"
	$(call py_for,$(PYV_$*)) -m venv .venv/$*
	.venv/$*/bin/python -m pip install -q --disable-pip-version-check \
	    "$(BPY_$*)" -r $(REQ_$(PYV_$*))
	@touch $@

venv: $(foreach v,$(sort $(BLENDER) $(MAIN)),.venv/$(v)/.ready)

# The engine also runs inside Blender 5.x on numpy 2: the core tests run there too
# (`make test NUMPY2=` skips that).
NUMPY2  ?= 5.3

test: test-core test-core-numpy2 test-blender

test-core-numpy2: $(foreach v,$(NUMPY2),.venv/$(v)/.ready)
	@set -e; for v in $(NUMPY2); do \
	    echo "== core tests on the Python and numpy of bpy $$v"; \
	    .venv/$$v/bin/python -m pytest tests/core -q; \
	done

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

# takes outside the robust table's splits: other sensor models, rigs, seeds (docs/accuracy.md)
bench-stress: .venv/$(MAIN)/.ready
	$(VPY) bench/bench_stress.py

# Mutational fuzzing of every reader and of fuse end to end (not part of make test):
# FUZZ_N inputs per reader (default 10000), summary and reproducers in fuzz_out/.
fuzz: .venv/$(MAIN)/.ready
	$(VPY) tools/fuzz.py

clean:
	rm -rf dist wheels demo/out bench/results fuzz_out .pytest_cache
