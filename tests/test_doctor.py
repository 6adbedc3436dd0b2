"""`tgsformer doctor`: the facts a bug report needs, as text and as JSON, from a real process."""

from __future__ import annotations

import importlib.metadata as md
import json
import os
import platform
import subprocess
import sys

import torch


def run_doctor(tmp_path, *args: str, **env: str) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k not in ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DISTRO")}
    full.update(env)
    return subprocess.run([sys.executable, "-m", "tgsformer_ros.cli", "doctor", *args], env=full, cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)


def test_doctor_json_reports_this_installation(tmp_path):
    profile = tmp_path / "fastdds.xml"
    profile.write_text("<profiles/>")
    proc = run_doctor(tmp_path, "--json", FASTRTPS_DEFAULT_PROFILES_FILE=str(profile), ROS_DOMAIN_ID="17", RMW_IMPLEMENTATION="rmw_fastrtps_cpp")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert r["python"]["version"] == platform.python_version() and r["python"]["machine"] == platform.machine()
    assert r["torch"]["version"] == torch.__version__
    assert r["torch"]["build"] == (f"cuda {torch.version.cuda}" if torch.version.cuda else "cpu")
    assert r["torch"]["cuda_available"] == torch.cuda.is_available()
    assert len(r["torch"]["devices"]) == (torch.cuda.device_count() if torch.cuda.is_available() else 0)
    assert r["rclpy"]["installed"] and r["rclpy"]["rmw_implementation"] == "rmw_fastrtps_cpp"
    try:  # the venv's wheel says its distro in its name
        assert r["rclpy"]["version"] == md.version("ros-rclpy")
        expected = next(d.metadata["Name"].split("-")[1] for d in md.distributions()
                        if (d.metadata["Name"] or "").startswith("ros-") and d.metadata["Name"].endswith("-rclpy") and d.metadata["Name"].count("-") == 2)
        assert r["rclpy"]["distro"] == expected
    except (md.PackageNotFoundError, StopIteration):  # a system install
        assert r["rclpy"]["distro"]
    assert r["tf2"]["tf2_msgs"] is True and r["tf2"]["tf2_msgs_location"].endswith("tf2_msgs")
    dds = r["dds"]
    assert dds["profile_in_use"] == str(profile)
    assert dds["profiles"] == [{"from": "FASTRTPS_DEFAULT_PROFILES_FILE", "path": str(profile), "exists": True}]
    assert dds["env"]["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp" and dds["domain_id"] == 17
    assert set(r["native"]["kernels"]) == {"splat_grid", "deformable_sample", "max_last_dim"}
    assert all(v.startswith("loaded ") for v in r["native"]["kernels"].values()), r["native"]
    assert r["problems"] == []


def test_doctor_names_a_broken_compiler(tmp_path):
    bad_cc = tmp_path / "broken-cc"
    bad_cc.write_text("#!/bin/sh\nexit 1\n")
    bad_cc.chmod(0o755)
    proc = run_doctor(tmp_path, "--json", CC=str(bad_cc), TGSFORMER_NATIVE_CACHE=str(tmp_path / "cache"))
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert all(v.startswith("unavailable") for v in r["native"]["kernels"].values())
    assert any("native kernel splat_grid unavailable" in p and "torch implementation runs instead" in p for p in r["problems"])


def test_doctor_text_names_problems(tmp_path):
    missing = tmp_path / "nope.xml"
    proc = run_doctor(tmp_path, FASTDDS_DEFAULT_PROFILES_FILE=str(missing), ROS_DOMAIN_ID="300")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert f"torch       {torch.__version__} build=" in out
    assert "rmw=rmw_fastrtps_cpp" in out and "tf2_msgs    yes" in out
    assert "native      splat_grid: loaded" in out
    assert "dds profile none (Fast DDS defaults)" in out
    assert f"FASTDDS_DEFAULT_PROFILES_FILE={missing} does not exist" in out
    assert "ROS_DOMAIN_ID=300 is not a domain id" in out


def test_doctor_names_the_cpu_isa_and_the_numerics_settings(tmp_path):
    """The facts that decide float results (why a golden replay may differ in the last bits)."""
    proc = run_doctor(tmp_path, "--json", ATEN_CPU_CAPABILITY="default", MKL_CBWR="COMPATIBLE")
    assert proc.returncode == 0, proc.stderr
    num = json.loads(proc.stdout)["numerics"]
    flags = next((line.split(":", 1)[1].split() for line in open("/proc/cpuinfo") if line.startswith("flags")), None) if os.path.exists("/proc/cpuinfo") else None
    if flags is not None:  # exactly the vector ISA flags the kernel reports
        assert num["vector_isa"] == sorted(f for f in flags if f.startswith(("sse4", "avx", "fma", "f16c", "amx")))
        assert ("avx512f" in num["vector_isa"]) == ("avx512f" in flags)
    assert num["torch_cpu_capability"] == "DEFAULT"  # ATEN_CPU_CAPABILITY=default took effect in that process
    assert num["env"]["ATEN_CPU_CAPABILITY"] == "default" and num["env"]["MKL_CBWR"] == "COMPATIBLE"
    assert num["blas"] and num["torch"] == torch.__version__
    text = run_doctor(tmp_path, ATEN_CPU_CAPABILITY="default").stdout
    assert "vector ISA:" in text and "torch CPU kernels DEFAULT" in text and "ATEN_CPU_CAPABILITY=default" in text
