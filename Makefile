# rgbd-servo build helper. Every target works on a fresh Debian 12 machine.
#   make demo   - install everything, run the servo demo (MuJoCo sim by default: rgbd-servo run)
#   make test   - install everything, run the test suite
VENV    ?= .venv
PY      := $(VENV)/bin/python
PIP     := $(VENV)/bin/pip
PYTHON  ?= python3
APT_PKGS := libusb-1.0-0 libosmesa6 libegl1 libgl1
# the tests also open the web view in headless Chromium
test: APT_PKGS += chromium
SUDO    := $(shell [ "$$(id -u)" = "0" ] || echo sudo)
export MUJOCO_GL ?= egl

.PHONY: setup system venv demo test lint bench clean

setup: system venv

system:
	@if command -v apt-get >/dev/null; then \
	  missing=$$(for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	  if [ -n "$$missing" ]; then \
	    echo "installing system packages: $$missing"; \
	    $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	  fi; \
	fi

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e ".[realsense,basler,panda,fr3,dev]"
	touch $@

demo: setup
	$(VENV)/bin/rgbd-servo run

# A test that hangs (a vendor runtime deadlocked holding the GIL) is killed by the
# watchdog in tests/conftest.py, which leaves its name in .pytest-hung; only then
# is the suite run once more. A failing test fails the target at once.
test: setup lint
	@rm -f .pytest-hung
	$(VENV)/bin/python -m pytest -q || { [ -f .pytest-hung ] && \
	  echo "*** test hung: $$(cat .pytest-hung) -- running the suite once more" && \
	  rm -f .pytest-hung && $(VENV)/bin/python -m pytest -q; }

# Quality gates, run first by `make test` (so in CI): lint, formatting, types of the checked packages.
LINT_DIRS  := drivers servo_app calibration tests
TYPED      := calibration/sample_file.py calibration/board_grids.py calibration/board_file.py calibration/board_views.py calibration/intrinsics_calib.py calibration/stereo_calib.py calibration/stereo_file.py calibration/eye_to_hand.py calibration/sim_board.py calibration/handeye_joint.py calibration/handeye_screen.py calibration/handeye_uncertainty.py calibration/kinematic_error.py calibration/handeye_inputs.py drivers servo_app/control servo_app/params.py servo_app/threads.py servo_app/__init__.py \
              servo_app/perception/registry.py servo_app/perception/types.py servo_app/loop/status.py \
              servo_app/perception/colour_model.py servo_app/perception/support_plane.py \
              servo_app/perception/target_cue.py servo_app/perception/cold_regions.py \
              servo_app/perception/mask_edges.py servo_app/perception/depth_scale.py \
              servo_app/perception/model_check.py servo_app/perception/track_mask.py servo_app/perception/symmetry_choice.py \
              servo_app/perception/footprint_split.py servo_app/perception/raised_outline.py servo_app/perception/border_check.py servo_app/perception/stereo_objects.py servo_app/endpoint servo_app/perception/colour_blob.py servo_app/perception/subpixel_edges.py servo_app/bench/machine.py servo_app/bench/stereo.py servo_app/record servo_app/view servo_app/experiments servo_app/commands/experiment.py
lint: venv
	$(VENV)/bin/ruff check $(LINT_DIRS)
	$(VENV)/bin/ruff format --check $(LINT_DIRS)
	$(VENV)/bin/mypy $(TYPED)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
