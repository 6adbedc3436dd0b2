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

.PHONY: venv torch demo test test-portable bench lint check-lock clean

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

# The golden check and the numeric reference tests as a smaller x86_64 CPU computes them: torch's
# ATen kernels without AVX2 / AVX-512, oneDNN at SSE4.1, MKL's reproducible SSE2 path, numpy
# without its x86-64-v3 / v4 dispatch (and, for the golden check, torch's path instead of our C
# kernels). A mismatch must be float rounding at a threshold (bags/golden_numerics.py). CI runs it.
SMALL_CPU := ATEN_CPU_CAPABILITY=default ONEDNN_MAX_CPU_ISA=SSE41 MKL_CBWR=COMPATIBLE NPY_DISABLE_CPU_FEATURES="X86_V3 X86_V4" OMP_NUM_THREADS=1
NUMERIC_TESTS := tests/test_golden_numerics.py tests/test_fast_paths.py tests/test_splat.py tests/test_cavf.py tests/test_native_kernels.py \
	tests/test_gaussians.py tests/test_model_modules.py tests/test_block_map.py tests/test_memory.py tests/test_losses.py tests/test_metrics.py

test-portable: venv
	env $(SMALL_CPU) TGSFORMER_NATIVE=0 $(PY) -m bags.golden check
	env $(SMALL_CPU) $(PY) -m pytest -q -p no:cacheprovider $(NUMERIC_TESTS)

bench: venv
	$(PY) benchmarks/bench_geometry.py

# every pin of the lock has a wheel on PyPI for Python 3.12 (x86_64 and aarch64)
check-lock: venv
	$(PY) .ci/check_lock.py --python-version 3.12 --arch x86_64 --arch aarch64

lint: venv   # ruff, configured in pyproject.toml (tests/test_lint.py runs the same check)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
