VENV ?= .venv
STAMP := $(VENV)/.densepack-installed

.PHONY: install demo test lint clean

$(STAMP): pyproject.toml scripts/install.sh
	VENV=$(VENV) bash scripts/install.sh
	touch $(STAMP)

install: $(STAMP)

# The main job on the embedded default: pack the Optimized sequence, print its table and picture path.
demo: install
	$(VENV)/bin/densepack pack --sequence optimized --json var/demo.json --png var/demo.png

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

test: install lint
	$(VENV)/bin/python -m pytest -q

clean:
	rm -rf var reports .pytest_cache .mypy_cache .ruff_cache
