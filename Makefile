# One-command set-up and entry points. Every target creates the virtual
# environment on first use (CPython 3.11, pinned requirements, ROS 2 Jazzy
# from PyPI wheels) and installs the workspace packages into it.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PACKAGES := $(wildcard src/*/setup.py)
STAMP := $(VENV)/.installed
# All DDS traffic stays on this machine; the domain is ours.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_DOMAIN_ID ?= 42

.PHONY: demo test bench colcon clean venv

venv: $(STAMP)

$(STAMP): requirements.txt $(PACKAGES)
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else \
	  "CPython 3.11 is required (the ROS 2 Jazzy wheels are cp311); set PYTHON=python3.11")'
	$(PYTHON) -m venv $(VENV)
	@# pip is pinned: newer pips drop the setup.py-develop editable path that
	@# honours setup.cfg's script_dir (lib/<pkg>/, where ros2 run looks).
	$(BIN)/python -m pip install --quiet --disable-pip-version-check pip==24.0
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps \
	  --no-build-isolation $(addprefix -e ,$(dir $(PACKAGES)))
	@# setup.cfg puts executables in lib/<pkg>/ (for ros2 run); put them on the venv's PATH too.
	for exe in $(VENV)/lib/exo_*/*; do [ -e "$$exe" ] || continue; ln -sf "$$(realpath $$exe)" $(BIN)/; done
	@test -x $(BIN)/exo || { echo "set-up: the exo command was not installed"; exit 1; }
	touch $@

# The main job: the paper's experiment (§IV) on the simulated arm and
# operator, 10 trials of each of the seven cases; report, figures and
# results.json in results/ (about 5 minutes on 2 cores).
demo: $(STAMP)
	$(BIN)/exo experiment --trials 10 --out results

test: $(STAMP)
	$(BIN)/python -m pytest tests

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

# The ROS 2 install layout: colcon builds ros2_ws (its src is ../src) and
# every declared executable must land in install/<pkg>/lib/<pkg>/.
colcon: $(STAMP)
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
	cd ros2_ws && PATH="$(CURDIR)/$(BIN):$$PATH" colcon build --event-handlers console_cohesion-
	$(BIN)/python tools/check_install.py ros2_ws/install src

clean:
	rm -rf $(VENV) ros2_ws/build ros2_ws/install ros2_ws/log .pytest_cache
