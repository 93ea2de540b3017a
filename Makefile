VENV ?= .venv
# the optional dependency groups installed (dev: tests and drivers' test doubles; the Docker image
# sets it empty): the stamp names them, so `make test` after a bare install installs dev
EXTRAS ?= dev
export EXTRAS
STAMP := $(VENV)/.densepack-installed-$(or $(EXTRAS),bare)

.PHONY: install browser demo test lint clean

$(STAMP): pyproject.toml scripts/install.sh
	VENV=$(VENV) bash scripts/install.sh
	rm -f $(VENV)/.densepack-installed*
	touch $(STAMP)

install: $(STAMP)

# the browser test needs Debian's headless Chromium; installed once, whatever the stamp says
browser:
	WITH_BROWSER=1 SYSTEM_ONLY=1 bash scripts/install.sh

# The console in sim mode: prints its URL, serves until Ctrl-C.
demo: install
	$(VENV)/bin/densepack serve

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

# the suite on two workers (a test that binds a fixed port keeps to one: xdist_group): 16 min
# alone here, 13 on two
test: install lint
	@[ -x /usr/lib/chromium/chromium-headless-shell ] || ls -d $${PLAYWRIGHT_BROWSERS_PATH:-$$HOME/.cache/ms-playwright}/chromium_headless_shell-* >/dev/null 2>&1 || $(MAKE) browser
	$(VENV)/bin/python -m pytest -q -n 2 --dist loadgroup

clean:
	rm -rf var .pytest_cache .mypy_cache .ruff_cache
