# The README's quick start: `make demo` and `make test` (each sets everything up first).
.PHONY: setup demo test

setup:
	bash scripts/setup.sh

demo: setup
	.venv/bin/priorzoo train --task drawer-open --obs state --frames 30000 --eval-every 10000 --out runs/demo

test: setup
	MUJOCO_GL=egl .venv/bin/python -m pytest -q
