# The commands of the README. Each sets up .venv first (CPU torch where there is no CUDA).
#   make run [ARGS="--config configs/minatar5.yaml ppo.clip=0.2"]   train (byot_ray.main)
#   make test [PYTEST_ARGS="tests/test_docs.py"]                     the test suite
#   make docs [DOCS_PORT=8000]                                       build the site strictly, serve it on 127.0.0.1
.PHONY: run test setup docs

DOCS_PORT ?= 8000

run: setup
	.venv/bin/python -m byot_ray.main $(ARGS)

test: setup
	.venv/bin/python -m pytest $(PYTEST_ARGS)

docs: setup
	.venv/bin/mkdocs build --strict
	.venv/bin/mkdocs serve --dev-addr 127.0.0.1:$(DOCS_PORT)

setup:
	@bash scripts/setup.sh
