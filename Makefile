# One command sets everything up and runs the main job (make demo); one sets up and runs all
# tests (make test). Both create .venv from the package index on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-full lint bench clean

# Each step must succeed (system-deps.sh exits non-zero when a package could not be installed);
# the stamp is written last, only then, so a failed setup is tried again by the next make. The
# filter hides setuptools' notice that an editable install of a package-dir layout uses an import
# hook ("Editable installation.", an InformationOnly warning that every such install prints).
$(STAMP): pyproject.toml scripts/system-deps.sh
	@rm -f $(STAMP)
	bash scripts/system-deps.sh
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	PYTHONWARNINGS='ignore:Editable installation' $(BIN)/pip install --quiet -e '.[test,opencl,glsl,render,fit,geometry,preview]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/sdfc --version
	$(BIN)/sdfc check examples/dataset/gyroid_3d.sdf --json
	$(BIN)/python -c "import numpy as np; np.save('demo_points.npy', np.random.default_rng(1).uniform(-0.1, 0.1, (8, 3)))"
	$(BIN)/sdfc eval examples/dataset/gyroid_3d.sdf --points demo_points.npy -o demo_values.npy --set a=6.5
	$(BIN)/python -c "import numpy as np; print('gyroid_3d at 8 points (numpy):', np.load('demo_values.npy'))"
	$(BIN)/sdfc eval examples/dataset/gyroid_3d.sdf --points demo_points.npy -o demo_values.npy --set a=6.5 --backend opencl
	$(BIN)/python -c "import numpy as np; print('gyroid_3d at 8 points (OpenCL):', np.load('demo_values.npy'))"
	$(BIN)/sdfc compile examples/dataset/gyroid_3d.sdf --target glsl | tail -n 12
	$(BIN)/sdfc render examples/scenes/multiscale_particles.sdf -o demo_render.png --size 160x160 --strategy gated-fmod --stats demo_stats.json
	$(BIN)/python -c "import json; s = json.load(open('demo_stats.json')); print('rendered demo_render.png:', {k: s[k] for k in ('strategy', 'hits', 'misses', 'steps_mean', 'kernel_ms', 'device')})"
	@rm -f demo_points.npy demo_values.npy demo_stats.json

# make test runs the slow, exhaustive tests at a quick size (tests/sizes.py), make test-full at full size
test: $(STAMP)
	$(BIN)/ruff check sdflang backends tests bench
	$(BIN)/python -m pytest -n auto --dist loadfile --durations=15

test-full: $(STAMP)
	$(BIN)/ruff check sdflang backends tests bench
	SDFLANG_TEST_FULL=1 $(BIN)/python -m pytest -n auto --dist loadfile --durations=15

bench: $(STAMP)
	$(BIN)/python bench/frontend.py
	$(BIN)/python bench/lipschitz.py
	$(BIN)/python bench/backends.py
	$(BIN)/python bench/tracer.py --examples

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
