# The two commands that matter: `make demo` (the main job) and `make test`. Both set up first.
.PHONY: setup test lint format demo clean

setup:
	@bash scripts/setup.sh

test: setup
	@bash scripts/test.sh

lint: setup
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .

format: setup
	.venv/bin/ruff format .
	.venv/bin/ruff check --fix .

demo:  # scripts/demo.sh sets up first
	@bash scripts/demo.sh

clean:
	rm -rf build install log .pytest_cache .ruff_cache
