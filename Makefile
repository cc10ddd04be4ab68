# aobake: `make help` lists the targets.
PY      := .venv/bin/python
STAMP   := .venv/.installed
ASSETS  := ../shared/assets

.DEFAULT_GOAL := help
.PHONY: help install demo test test-all lint docs assets compare bench bench-quick bench-smoke clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev,distributed]'
	@$(PY) -c "import moderngl; moderngl.create_standalone_context(backend='egl').release()" 2>/dev/null \
	  || echo "note: headless GL (EGL) cannot start; for the GL bake install: apt-get install libegl1 libgl1-mesa-dri libgles2"
	@command -v npm >/dev/null && npm install -s --prefix .venv/node gltf-validator >/dev/null 2>&1 \
	  || echo "note: npm or the gltf-validator package is missing: the tests skip the Khronos glTF validation"
	@touch $(STAMP)

install: $(STAMP) ## create .venv and install aobake editable with the dev and distributed extras

demo: $(STAMP) ## bake the built-in procedural scene into build/demo and say where the pictures are
	$(PY) -m aobake.cli demo -o build/demo --resolution 512 --samples 128

test: $(STAMP) ## run the test suite (what CI runs after make lint)
	$(PY) -m pytest -q

test-all: $(STAMP) ## the suite including slow checks, then every benchmark's smoke run
	$(PY) -m pytest -q -m ''
	$(MAKE) --no-print-directory bench-smoke

lint: $(STAMP) ## ruff, mypy (check_untyped_defs), import-linter (DESIGN.md's layers), the generated docs, mkdocs --strict
	$(PY) -m ruff check aobake tests scripts
	$(PY) -m mypy
	.venv/bin/lint-imports
	$(PY) scripts/dev/docs_reference.py --check
	NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --quiet --site-dir build/site

docs: $(STAMP) ## build the docs site (mkdocs.yml, docs/) into build/site; the reference pages regenerated first
	$(PY) scripts/dev/docs_reference.py
	NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --site-dir build/site

assets: $(STAMP) ## bake configs/*.toml into build/assets/NAME (only what changed; see configs/examples.toml)
	$(PY) -m aobake.cli batch $(filter-out configs/default.toml,$(wildcard configs/*.toml)) -o build/assets

compare: $(STAMP) ## RT vs GL agreement on the demo scene, spot and fandisk (thresholds: docs/guides/hardware-bake.md)
	$(PY) -m scripts.bench.ci_compare --out build/compare

bench: $(STAMP) ## run time against error (scripts/bench/bench_time_error.py): table, JSON and plot in build/bench
	$(PY) -m scripts.bench.bench_time_error --out build/bench

bench-quick: $(STAMP) ## the same at 512² with fewer counts (under 5 minutes)
	$(PY) -m scripts.bench.bench_time_error --quick --out build/bench-quick

BENCHES := $(sort $(basename $(notdir $(filter-out scripts/bench/_%,$(wildcard scripts/bench/*.py)))))

bench-smoke: $(STAMP) ## every benchmark in scripts/bench at toy sizes (--smoke): fails on any crash
	@mkdir -p build/bench-smoke; for b in $(BENCHES); do \
	  t=$$(date +%s); log=build/bench-smoke/$$b.log; \
	  $(PY) -m scripts.bench.$$b --smoke > $$log 2>&1 \
	    || { tail -n 30 $$log; echo "bench-smoke: $$b failed (whole log: $$log)"; exit 1; }; \
	  echo "  $$b: ok, $$(( $$(date +%s) - t )) s"; \
	done

clean: ## remove build outputs (keeps .venv)
	rm -rf build .pytest_cache
