"""tgsformer_core must import neither rclpy nor any ROS message package."""

import subprocess
import sys

ROS_MODULES = ("rclpy", "sensor_msgs", "geometry_msgs", "std_msgs", "nav_msgs", "visualization_msgs", "rosbags", "builtin_interfaces")


def test_core_imports_no_ros():
    code = (
        "import sys, pkgutil, importlib, tgsformer_core\n"
        "for m in pkgutil.walk_packages(tgsformer_core.__path__, 'tgsformer_core.'):\n"
        "    importlib.import_module(m.name)\n"
        f"bad = [m for m in sys.modules if m.split('.')[0] in {ROS_MODULES!r}]\n"
        "print('LOADED', sorted(bad))\n"
        "assert not bad, bad\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "LOADED []" in out.stdout


def test_public_api_is_exported_lazily():
    """``import tgsformer_core`` names the public API, and the light modules stay light: importing
    ``tgsformer_core.classes`` (as msg_conversions does) must not pull in torch."""
    code = (
        "import sys, tgsformer_core.classes\n"
        "assert 'torch' not in sys.modules, 'classes pulled in torch'\n"
        "import tgsformer_core\n"
        "for name in tgsformer_core.__all__:\n"
        "    obj = getattr(tgsformer_core, name)\n"
        "    assert obj.__name__ == name, (name, obj)\n"
        "print('OK', len(tgsformer_core.__all__))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "OK 9" in out.stdout


def test_errors_share_one_base_and_checks_raise_the_right_kind():
    """Callers can catch every error the core raises on purpose with one class; a value of the
    wrong type is a TypeError, a value out of range an InputError (a ValueError)."""
    import pytest

    from tgsformer_core.checks import check_in_range, check_positive, check_shape
    from tgsformer_core.data import DataError
    from tgsformer_core.errors import InputError, MapFileError, TGSFormerError
    from tgsformer_core.models.checkpoint import CheckpointError
    from tgsformer_core.models.config import ConfigError

    for cls in (InputError, ConfigError, CheckpointError, DataError, MapFileError):
        assert issubclass(cls, TGSFormerError) and issubclass(cls, ValueError)
    assert check_positive("x", 2) == 2.0
    assert check_positive("x", 0, allow_zero=True) == 0.0
    with pytest.raises(InputError, match=r"x: expected a finite number > 0, got 0"):
        check_positive("x", 0)
    with pytest.raises(InputError, match="finite"):
        check_positive("x", float("inf"))
    with pytest.raises(TypeError, match="x: expected a number"):
        check_positive("x", "3")
    with pytest.raises(TypeError):
        check_positive("x", True)
    with pytest.raises(InputError, match=r"\[0.0, 1.0\]"):
        check_in_range("p", 1.5, 0.0, 1.0)
    import numpy as np

    check_shape("a", np.zeros((2, 3)), (None, 3))
    with pytest.raises(InputError, match=r"a: expected shape \[\*, 4\], got \[2, 3\]"):
        check_shape("a", np.zeros((2, 3)), (None, 4))
    with pytest.raises(TypeError):
        check_shape("a", [1, 2], (2,))
