VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.vfkit-installed

.PHONY: run demo test lint bench docs clean

$(STAMP): pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PIP) install --quiet -c constraints.txt --upgrade pip
	$(PIP) install --quiet -c constraints.txt -e '.[test,bench,docs,ray,ndi]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/vfkit station

demo: $(STAMP)
	$(VENV)/bin/vfkit demo

test: $(STAMP)
	tools/test-deps.sh
	$(VENV)/bin/ruff check src tests examples
	$(PY) -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/vfkit bench

docs: $(STAMP)
	tools/test-deps.sh
	$(PY) tools/guide_screenshots.py docs/guide/img
	$(VENV)/bin/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) build site *.egg-info src/*.egg-info .pytest_cache
