"""The DDS set-up the mapper needs so that large best-effort images are not lost.

Fast DDS's default shared-memory transport loses most best-effort samples larger than the
*publisher's* segment (512 KiB), i.e. every 640x480 image; the node cannot configure the camera
driver, so it makes its own participant UDP-only with a large receive buffer
(``config/fastdds_large_data.xml``, see the comment in it for the measurements), and checks the
kernel limit that caps that buffer. :func:`apply_profile` runs before ``rclpy.init``;
:func:`check_transport` runs in the node and logs what is wrong through the ROS logger.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PROFILE_NAME = "fastdds_large_data.xml"
PROFILE_VARS = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")
OPT_OUT = "TGSFORMER_DDS_PROFILE"
"""``TGSFORMER_DDS_PROFILE=off`` keeps the node on the RMW's defaults."""
MIN_RMEM_BYTES = 4 * 2**20
"""Below this ``net.core.rmem_max`` the node warns (4 MiB: measured enough at 5 Hz 640x480 RGB-D)."""
RMEM_PATH = Path("/proc/sys/net/core/rmem_max")


def profile_path() -> Path | None:
    """The shipped profile: ``<share>/tgsformer_ros/config`` (colcon / pip) or the source tree."""
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "config" / PROFILE_NAME, Path(sys.prefix) / "share" / "tgsformer_ros" / "config" / PROFILE_NAME]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / "tgsformer_ros" / "config" / PROFILE_NAME)
    return next((p for p in candidates if p.is_file()), None)


def uses_fastdds(environ=os.environ) -> bool:
    rmw = environ.get("RMW_IMPLEMENTATION", "")
    return rmw == "" or "fastrtps" in rmw or "fastdds" in rmw


def profile_variable(environ=os.environ) -> str:
    """``FASTDDS_...`` for Fast DDS 3 (it installs ``share/fastdds``), else ``FASTRTPS_...``
    (Fast DDS 2.x, Jazzy, reads only that one; 3.x reads it too, with a deprecation warning)."""
    prefixes = [sys.prefix, *environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    if any(p and (Path(p) / "share" / "fastdds").is_dir() for p in prefixes):
        return "FASTDDS_DEFAULT_PROFILES_FILE"
    return "FASTRTPS_DEFAULT_PROFILES_FILE"


def apply_profile(environ=os.environ) -> str | None:
    """Point Fast DDS at the shipped profile unless the user chose one; before ``rclpy.init``.

    Returns a one-line note of what was done (logged by the node once it has a logger), or None.
    """
    if environ.get(OPT_OUT, "").lower() in ("off", "0", "false", "no"):
        return f"{OPT_OUT}={environ[OPT_OUT]}: the shipped Fast DDS profile is not applied"
    if not uses_fastdds(environ):
        return None
    chosen = next((v for v in PROFILE_VARS if v in environ), None)
    if chosen:  # the user's choice, an empty value included (= Fast DDS's defaults)
        return f"Fast DDS profile from {chosen}={environ[chosen]!r} (the user's; the shipped one is not applied)"
    path = profile_path()
    if path is None:
        return None
    var = profile_variable(environ)
    environ[var] = str(path)
    return f"Fast DDS profile {path} applied ({var}): UDP-only input with a large receive buffer, so large best-effort images are not lost"


def read_rmem_max(path: Path = RMEM_PATH) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def transport_problems(environ=os.environ, rmem_max: int | None = -1) -> list[str]:
    """What will make large best-effort images go missing, as sentences (empty = nothing)."""
    if not uses_fastdds(environ):
        return []
    out = []
    profile = next((environ[v] for v in PROFILE_VARS if environ.get(v)), None)
    shipped = profile_path()
    if profile is None:
        out.append(
            "no Fast DDS profile is set: best-effort images larger than 512 KiB (640x480 colour or depth) are mostly lost "
            f"through shared memory; export FASTRTPS_DEFAULT_PROFILES_FILE={shipped or 'config/' + PROFILE_NAME} (Jazzy; FASTDDS_... on Kilted)"
        )
    elif not Path(profile).is_file():
        out.append(f"the Fast DDS profile {profile} does not exist: Fast DDS falls back to its defaults and large best-effort images are lost")
    rmem = read_rmem_max() if rmem_max == -1 else rmem_max
    if rmem is not None and rmem < MIN_RMEM_BYTES:
        out.append(
            f"net.core.rmem_max is {rmem} bytes (< {MIN_RMEM_BYTES}): the UDP receive buffer is capped there and fragments of "
            "large images are dropped; run: sudo sysctl -w net.core.rmem_max=16777216 (persist it in /etc/sysctl.d/)"
        )
    return out

APPLIED_NOTE: str | None = None
"""What :func:`apply_profile` did in this process (``main`` sets it; the node logs it)."""
