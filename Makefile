# The two commands the README starts with: make run, make test.
.PHONY: setup run test

setup:
	bash scripts/setup.sh

run: setup
	.venv/bin/tso-app run --fake

test: setup
	.venv/bin/python -m pytest $(PYTEST_ARGS)
