# Two commands on a fresh machine; each does its own set-up.
#   make demo   run the main job on the embedded default task set (tabletop)
#   make test   run the test suite (the same command CI runs)

.PHONY: demo test lint

demo:
	scripts/setup.sh run
	.venv/bin/capfloor search

test:
	scripts/setup.sh test
	CAPFLOOR_NO_SKIP=$${CAPFLOOR_NO_SKIP:-1} .venv/bin/python -m pytest

lint:
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
