# The README's quick start: `make demo` and `make test` (each sets everything up first).
.PHONY: setup demo test lint reproduce

setup:
	bash scripts/setup.sh

demo: setup
	.venv/bin/priorzoo bench --prior policy=discretized-50 --out runs/demo

test: setup
	MUJOCO_GL=egl .venv/bin/python -m pytest -n auto --durations=15  # one test process per core; the slowest listed

lint: setup
	.venv/bin/python -m ruff check priorzoo tests benchmarks scripts

reproduce: setup  # the paper's figures at CPU scale; long, resumable (scripts/reproduce.sh)
	bash scripts/reproduce.sh
