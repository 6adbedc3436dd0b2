# Two commands for newcomers: `make demo` and `make test`. Both build .venv from nothing first.
# `make venv TORCH=cpu|cuda|auto` picks the torch build (auto: CUDA when an NVIDIA driver is present).
PYTHON ?= python3
VENV   ?= .venv
TORCH  ?= auto
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
IFACES := tgsformer_ros/interfaces
# the interface packages build_interfaces.py builds into the venv (tf2_msgs, vision_msgs, tgsformer_interfaces)
IFACE_SRC := $(IFACES)/build_interfaces.py $(IFACES)/wheel_python_includes.cmake $(wildcard $(IFACES)/*/CMakeLists.txt $(IFACES)/*/package.xml $(IFACES)/*/msg/*.msg $(IFACES)/*/srv/*.srv)

.PHONY: venv torch demo test bench lint check-lock clean

venv: $(STAMP)

# exit 3 when the venv's ros-rclpy is not the lock's (e.g. a venv made from the Kilted lock):
# installing the Jazzy lock over it would leave the other distribution's libraries behind
define STALE_ROS
import importlib.metadata as m, re, sys
try: v = m.version("ros-rclpy")
except m.PackageNotFoundError: sys.exit(0)
sys.exit(0 if re.search(r"^ros-rclpy==" + re.escape(v) + r"\b", open("requirements.lock").read(), re.M) else 3)
endef
export STALE_ROS

$(STAMP): requirements.lock setup.py tgsformer_ros/venv_torch.py $(IFACE_SRC)
	@$(PY) -c "$$STALE_ROS" 2>/dev/null; if [ $$? -eq 3 ]; then echo "$(VENV) has another ROS distribution's rclpy than requirements.lock: recreating it"; rm -rf $(VENV); fi
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) tgsformer_ros/venv_torch.py --torch $(TORCH)
	$(PY) -m pip install --quiet -r requirements.lock
	$(PY) tgsformer_ros/venv_torch.py --torch $(TORCH) --check
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) $(IFACES)/build_interfaces.py
	@touch $(STAMP)

# switch the torch build of an existing venv: make torch TORCH=cuda
torch:
	$(PY) tgsformer_ros/venv_torch.py --torch $(TORCH)
	$(PY) tgsformer_ros/venv_torch.py --torch $(TORCH) --check

demo: venv   # make demo TF=1: the camera pose from /tf + /tf_static instead of the pose topic
	$(PY) -m tgsformer_ros.cli demo $(if $(TF),--tf)

test: venv
	$(PY) -m pytest -q tests

bench: venv
	$(PY) benchmarks/bench_geometry.py

# every pin of the lock has a wheel on PyPI for Python 3.12 (x86_64 and aarch64)
check-lock: venv
	$(PY) .ci/check_lock.py --python-version 3.12 --arch x86_64 --arch aarch64

lint: venv   # ruff, configured in pyproject.toml (tests/test_lint.py runs the same check)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
