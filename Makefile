# Two commands on a fresh machine; each does its own set-up.
#   make demo   run the main job on the embedded default task set (tabletop)
#   make test   run the test suite (the same command CI runs)
# And the documentation (docs/, MkDocs): make docs serves it, make docs-build builds site/ strictly.

.PHONY: demo test lint docs docs-build

demo:
	scripts/setup.sh run
	.venv/bin/capfloor search

test:
	scripts/setup.sh test
	CAPFLOOR_NO_SKIP=$${CAPFLOOR_NO_SKIP:-1} .venv/bin/python -m pytest

lint:
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .

docs: .venv/bin/mkdocs
	.venv/bin/mkdocs serve

docs-build: .venv/bin/mkdocs
	.venv/bin/mkdocs build --strict

# mkdocs comes with the test set-up (the dev extra).
.venv/bin/mkdocs:
	scripts/setup.sh test
