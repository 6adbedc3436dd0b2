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
