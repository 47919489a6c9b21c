# beaconloc developer entry points. Both targets create .venv and install everything on first use.
#   make demo   - the main job on the built-in default (Robot@Factory Lite world)
#   make test   - the whole test suite: C++ (GoogleTest via ctest) then Python (pytest)
PYTHON ?= python3
VENV   ?= .venv
CMAKE_BUILD ?= build/cpp
BIN := $(VENV)/bin
SOURCES := $(shell find cpp bindings src -type f \( -name '*.cpp' -o -name '*.hpp' -o -name '*.h' \)) CMakeLists.txt pyproject.toml

.PHONY: demo test test-cpp test-python bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip

$(VENV)/.installed: $(BIN)/python $(SOURCES)
	$(BIN)/python -m pip install "scikit-build-core>=0.10" "nanobind>=2.0"
	$(BIN)/python -m pip install --no-build-isolation -e ".[test,serial,ros2,survey]"
	touch $@

demo: $(VENV)/.installed
	$(BIN)/beaconloc demo --out out/demo

test-cpp:
	cmake -S . -B $(CMAKE_BUILD) -G Ninja -DCMAKE_BUILD_TYPE=Release
	cmake --build $(CMAKE_BUILD) -j 2
	ctest --test-dir $(CMAKE_BUILD) --output-on-failure

test-python: $(VENV)/.installed
	$(BIN)/python -m pytest

test: test-cpp test-python

bench: $(VENV)/.installed
	$(BIN)/python -m bench.run_all

clean:
	rm -rf build out $(VENV)
