# Two entry points, each of which creates .venv when it is missing:
#   make demo   set up, then render every solution figure and figures/REPORT.md
#   make test   set up, then run the project's whole test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# torch is installed first and pinned, by tools/setup_torch.py: with no GPU it
# installs a CPU build (PyTorch's CPU wheel index, or a CPU wheel pip is configured to find)
# instead of the multi-GB CUDA build; with a GPU, PyPI's default build. TORCH_PIP_ARGS, when
# given, is passed to pip as it is and skips that choice, e.g.
# TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cuXYZ" for one CUDA build.
TORCH_SPEC ?= torch==2.13.0
TORCH_PIP_ARGS ?=

.PHONY: setup demo test grade bench lint stubs data clean

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python tools/setup_torch.py --quiet --spec "$(TORCH_SPEC)" \
		$(if $(TORCH_PIP_ARGS),--pip-args="$(TORCH_PIP_ARGS)")
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@

setup: $(BIN)/.installed

demo: setup
	$(BIN)/course figures --solutions --out figures

# The project's tests run in TEST_JOBS processes (pytest-xdist), each test file whole in
# one of them, so that a file's shared fixtures are built once.
TEST_JOBS ?= 2

test: setup
	$(BIN)/python -m pytest tests -n $(TEST_JOBS) --dist loadfile

# Ends on the score: failing tests are part of a score (pytest's exit 1), not an error of make.
grade: setup
	@$(BIN)/course grade || [ $$? -eq 1 ]

bench: setup
	$(BIN)/python -m pip install --quiet -e ".[bench]"
	$(BIN)/python bench/bench_fundamental.py
	$(BIN)/python bench/bench_sfm.py
	$(BIN)/python bench/bench_ba.py
	$(BIN)/python bench/bench_grading.py

lint: setup
	$(BIN)/ruff check .

stubs: setup
	$(BIN)/python -m solutions.make_stubs

data: setup
	$(BIN)/course data

clean:
	rm -rf $(VENV) figures .pytest_cache
