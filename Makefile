.PHONY: run test bench assets lint
run:
	bash scripts/run.sh
test:
	bash scripts/test.sh
bench:
	bash scripts/setup.sh && .venv/bin/floorlp bench
assets:
	bash scripts/setup.sh && .venv/bin/python assets/make_default_scene.py
lint:
	.venv/bin/ruff check app solvers tests assets && .venv/bin/mypy
