"""``tgsformer doctor``: what a bug report needs to know about this installation.

Prints Python, torch (version, CPU / CUDA build, the devices it sees), rclpy (version, ROS distro,
the RMW implementation), whether tf2_msgs is importable and from where, the numerics (the CPU's
vector instruction sets, torch's CPU kernels and BLAS, the variables that change float results:
``tgsformer_core.numerics``), and the DDS set-up the
process would use (``RMW_IMPLEMENTATION``, ``ROS_DOMAIN_ID``, the Fast DDS profile files). ``--json``
prints the same as one JSON object. Nothing here starts a node or touches the network.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import importlib.util
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

# rclpy major version -> ROS 2 distribution, for an rclpy that does not say (no ROS_DISTRO, no
# ros-<distro>-rclpy wheel): humble 3.x, jazzy 7.x, kilted 9.x; anything else is reported as unknown.
RCLPY_MAJOR_TO_DISTRO = {3: "humble", 7: "jazzy", 9: "kilted"}
DDS_ENV = (
    "RMW_IMPLEMENTATION",
    "ROS_DOMAIN_ID",
    "ROS_AUTOMATIC_DISCOVERY_RANGE",
    "ROS_STATIC_PEERS",
    "ROS_LOCALHOST_ONLY",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_BUILTIN_TRANSPORTS",
    "CYCLONEDDS_URI",
)
# Fast DDS also loads this file from the working directory when no profile variable is set.
FASTDDS_CWD_PROFILE = "DEFAULT_FASTRTPS_PROFILES.xml"


def _dist_version(*names: str) -> str | None:
    for name in names:
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            continue
    return None


def python_info() -> dict[str, Any]:
    return {
        "version": platform.python_version(),
        "implementation": platform.python_implementation(),
        "executable": sys.executable,
        "prefix": sys.prefix,
        "machine": platform.machine(),
        "platform": platform.platform(),
    }


def torch_info() -> dict[str, Any]:
    try:
        import torch
    except Exception as err:  # noqa: BLE001 - any import failure is what the report must show
        return {"installed": False, "error": f"{type(err).__name__}: {err}"}
    cuda = torch.version.cuda
    hip = getattr(torch.version, "hip", None)
    build = f"cuda {cuda}" if cuda else (f"rocm {hip}" if hip else "cpu")
    info: dict[str, Any] = {
        "installed": True,
        "version": torch.__version__,
        "build": build,
        "cuda_version": cuda,
        "cuda_available": bool(torch.cuda.is_available()),
        "devices": [],
        "threads": torch.get_num_threads(),
        "location": str(Path(torch.__file__).parent),
    }
    if info["cuda_available"]:
        for i in range(torch.cuda.device_count()):
            p = torch.cuda.get_device_properties(i)
            info["devices"].append({"index": i, "name": p.name, "memory_gib": round(p.total_memory / 2**30, 1), "capability": f"{p.major}.{p.minor}"})
    return info


def native_info() -> dict[str, Any]:
    """The C kernels of the inference hot paths (``tgsformer_core.geometry.native``): built / loaded or why not."""
    try:
        from tgsformer_core.geometry import native
    except Exception as err:  # noqa: BLE001 - an import failure is what the report must show
        return {"error": f"{type(err).__name__}: {err}", "kernels": {}}
    for kernel in (native.splat_grid_kernel, native.deformable_sample_kernel, native.max_last_dim_kernel):
        kernel()
    return {"enabled": native.native_enabled(), "cache": str(native.cache_dir()), "kernels": native.native_status()}


def numerics_info() -> dict[str, Any]:
    """What decides this machine's float results (two CPUs can differ in the last bits; the golden
    check tolerates that only at thresholds: bags/golden_numerics.py)."""
    try:
        from tgsformer_core.numerics import machine_numerics
    except Exception as err:  # noqa: BLE001 - an import failure is what the report must show
        return {"error": f"{type(err).__name__}: {err}"}
    return machine_numerics()


def ros_distro(rclpy_version: str | None) -> tuple[str | None, str]:
    """(distro, how it was found)."""
    if os.environ.get("ROS_DISTRO"):
        return os.environ["ROS_DISTRO"], "ROS_DISTRO"
    for dist in md.distributions():
        name = (dist.metadata["Name"] or "").lower().replace("_", "-")
        if name.startswith("ros-") and name.endswith("-rclpy") and name.count("-") == 2:
            return name.split("-")[1], f"{dist.metadata['Name']} {dist.version}"
    if rclpy_version:
        distro = RCLPY_MAJOR_TO_DISTRO.get(int(rclpy_version.split(".")[0]))
        return distro, f"rclpy {rclpy_version}"
    return None, "no rclpy"


def rclpy_info() -> dict[str, Any]:
    if importlib.util.find_spec("rclpy") is None:
        return {"installed": False, "error": "rclpy is not importable (source a ROS 2 install or use make venv)"}
    info: dict[str, Any] = {"installed": True}
    try:
        import rclpy
        from rclpy.utilities import get_rmw_implementation_identifier
    except Exception as err:  # noqa: BLE001 - a broken ROS install is what the report must show
        return {"installed": True, "error": f"import rclpy failed: {type(err).__name__}: {err}"}
    # the PyPI wheel is ros-rclpy; a colcon / apt install registers a plain rclpy distribution
    info["version"] = _dist_version("ros-rclpy", "rclpy")
    info["location"] = str(Path(rclpy.__file__).parent)
    info["distro"], info["distro_from"] = ros_distro(info["version"])
    try:
        info["rmw_implementation"] = get_rmw_implementation_identifier()
    except Exception as err:  # noqa: BLE001 - e.g. RMW_IMPLEMENTATION names one that is not installed
        info["rmw_implementation"] = None
        info["error"] = f"cannot load the RMW implementation: {type(err).__name__}: {err}"
    return info


def tf2_info() -> dict[str, Any]:
    info: dict[str, Any] = {"tf2_msgs": False, "tf2_ros": importlib.util.find_spec("tf2_ros") is not None}
    try:
        import tf2_msgs
        from tf2_msgs.msg import TFMessage  # noqa: F401 - the import is the check
    except Exception as err:  # noqa: BLE001
        info["error"] = f"{type(err).__name__}: {err} (make venv builds it; with a system ROS: apt install ros-$ROS_DISTRO-tf2-msgs)"
        return info
    info["tf2_msgs"] = True
    info["tf2_msgs_location"] = str(Path(tf2_msgs.__file__).parent)
    return info


def dds_info() -> dict[str, Any]:
    env = {k: os.environ.get(k) for k in DDS_ENV}
    profiles = []
    for k in ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        if env[k]:
            profiles.append({"from": k, "path": env[k], "exists": Path(env[k]).is_file()})
    cwd_profile = Path.cwd() / FASTDDS_CWD_PROFILE
    if not profiles and cwd_profile.is_file():
        profiles.append({"from": "working directory", "path": str(cwd_profile), "exists": True})
    domain = env["ROS_DOMAIN_ID"]
    return {
        "env": env,
        "profiles": profiles,
        "profile_in_use": profiles[0]["path"] if profiles and profiles[0]["exists"] else None,
        "domain_id": int(domain) if domain and domain.isdigit() else (domain or 0),
    }


def problems(report: dict[str, Any]) -> list[str]:
    out = []
    t = report["torch"]
    if not t["installed"]:
        out.append(f"torch is not importable: {t['error']}")
    elif t["cuda_version"] and not t["cuda_available"]:
        out.append(f"torch is a CUDA {t['cuda_version']} build but sees no GPU (driver missing or CUDA_VISIBLE_DEVICES empty): the model runs on the CPU")
    n = report["native"]
    if n.get("error"):
        out.append(f"native kernels: {n['error']}")
    for name, status in n["kernels"].items():
        if status.startswith("unavailable"):
            out.append(f"native kernel {name} {status}: the torch implementation runs instead (slower; install a C compiler or set CC)")
    r = report["rclpy"]
    if r.get("error"):
        out.append(r["error"])
    if not report["tf2"]["tf2_msgs"]:
        out.append(f"tf2_msgs is not importable: {report['tf2'].get('error')}")
    for p in report["dds"]["profiles"]:
        if not p["exists"]:
            out.append(f"{p['from']}={p['path']} does not exist: Fast DDS falls back to its defaults")
    d = report["dds"]["domain_id"]
    if isinstance(d, str) or not 0 <= d <= 232:
        out.append(f"ROS_DOMAIN_ID={d!r} is not a domain id (0..232; 0..101 avoids ephemeral ports)")
    return out


def collect() -> dict[str, Any]:
    report: dict[str, Any] = {
        "tgsformer": {"version": _dist_version("tgsformer_ros", "tgsformer-ros"), "location": str(Path(__file__).resolve().parent.parent)},
        "python": python_info(),
        "numpy": _dist_version("numpy"),
        "torch": torch_info(),
        "native": native_info(),
        "numerics": numerics_info(),
        "rclpy": rclpy_info(),
        "tf2": tf2_info(),
        "dds": dds_info(),
    }
    report["problems"] = problems(report)
    return report


def format_text(r: dict[str, Any]) -> str:
    t, ros, tf2, dds = r["torch"], r["rclpy"], r["tf2"], r["dds"]
    lines = [
        f"tgsformer   {r['tgsformer']['version']} ({r['tgsformer']['location']})",
        f"python      {r['python']['version']} {r['python']['implementation']} on {r['python']['machine']} ({r['python']['executable']})",
        f"numpy       {r['numpy']}",
    ]
    if t["installed"]:
        dev = ", ".join(f"cuda:{d['index']} {d['name']} {d['memory_gib']} GiB" for d in t["devices"]) or "cpu only"
        lines.append(f"torch       {t['version']} build={t['build']} devices: {dev}")
    else:
        lines.append(f"torch       not importable ({t['error']})")
    nat = r["native"]
    kernels = ", ".join(f"{k}: {v.split(' ')[0]}" for k, v in nat["kernels"].items()) or nat.get("error", "none")
    lines.append(f"native      {kernels} (cache {nat.get('cache')})")
    num = r["numerics"]
    if "error" in num:
        lines.append(f"numerics    {num['error']}")
    else:
        env = " ".join(f"{k}={v}" for k, v in num["env"].items()) or "none set"
        lines.append(f"cpu         {num['cpu']} ({num['machine']}), vector ISA: {' '.join(num['vector_isa']) or 'unknown'}")
        lines.append(f"numerics    torch CPU kernels {num['torch_cpu_capability']}, BLAS {num['blas']}, {num['threads']} threads; variables: {env}")
    if ros["installed"] and "version" in ros:
        lines.append(f"rclpy       {ros['version']} distro={ros['distro']} (from {ros['distro_from']}) rmw={ros['rmw_implementation']} ({ros['location']})")
    else:
        lines.append(f"rclpy       {ros.get('error')}")
    lines.append(f"tf2_msgs    {'yes (' + tf2['tf2_msgs_location'] + ')' if tf2['tf2_msgs'] else 'no'}; tf2_ros {'yes' if tf2['tf2_ros'] else 'no'}")
    prof = dds["profile_in_use"] or "none (Fast DDS defaults)"
    lines.append(f"dds profile {prof}")
    for k, v in dds["env"].items():
        lines.append(f"  {k}={v if v is not None else '(unset)'}")
    lines.append("problems    " + ("none" if not r["problems"] else ""))
    lines += [f"  - {p}" for p in r["problems"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tgsformer doctor", description="Print what a bug report needs: Python, torch build and device, rclpy distro and RMW, tf2_msgs, DDS set-up.")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = p.parse_args(argv)
    report = collect()
    print(json.dumps(report, indent=2) if args.json else format_text(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
