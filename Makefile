# The commands of the README. Each sets up .venv first (CPU torch where there is no CUDA).
#   make run [ARGS="--config configs/minatar5.yaml ppo.clip=0.2"]   train (byot_ray.main)
#   make test [PYTEST_ARGS="tests/test_docs.py"]                     the test suite (what .ci/run runs)
#   make test-fast [PYTEST_ARGS=...]                                 the tests that start no Ray, no child process, train no run
#   make docs [DOCS_PORT=8000]                                       build the site strictly, serve it on 127.0.0.1
.PHONY: run test test-fast setup docs

DOCS_PORT ?= 8000

run: setup
	.venv/bin/python -m byot_ray.main $(ARGS)

test: setup
	.venv/bin/python -m pytest $(PYTEST_ARGS)

# markers: pyproject.toml's [tool.pytest.ini_options]; tests/conftest.py applies and checks them
test-fast: setup
	.venv/bin/python -m pytest -m "not (ray or subprocess or slow)" $(PYTEST_ARGS)

docs: setup
	.venv/bin/mkdocs build --strict
	.venv/bin/mkdocs serve --dev-addr 127.0.0.1:$(DOCS_PORT)

setup:
	@bash scripts/setup.sh
