"""Where the mapper may read and write map files (no ROS import: tested on its own).

Any peer on the DDS domain can call ``~/save_map`` and set parameters, so ``map_path`` is not
trusted: it names a file *inside* ``map_dir`` (fixed at start-up, read-only), with no absolute
path, no ``..`` and no symlink leading out of the folder. ``allow_any_map_path`` (read-only,
for a user who really wants the old behaviour) lifts the restriction.

Compatibility: a node started with a ``map_path`` and no ``map_dir`` (how 0.2 was configured)
gets ``map_dir`` = that file's folder and ``map_path`` = its name, so existing launch files keep
working, and a peer can then only write inside that folder.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePath


class MapPathError(ValueError):
    """``map_path`` / ``map_dir`` would let a save or load leave the map folder."""


def default_map_dir() -> Path:
    """``$ROS_HOME/tgsformer_maps`` (``~/.ros/tgsformer_maps`` when ROS_HOME is unset)."""
    home = os.environ.get("ROS_HOME") or os.path.join(os.path.expanduser("~"), ".ros")
    return Path(home) / "tgsformer_maps"


def check_map_name(map_path: str) -> str | None:
    """Reason why ``map_path`` cannot name a file inside the map folder (None when it can)."""
    if not isinstance(map_path, str):
        return f"expected a string, got {type(map_path).__name__}"
    if map_path == "":
        return None  # "no map file": save refuses, load is skipped
    if "\x00" in map_path:
        return "contains a NUL byte"
    p = PurePath(map_path)
    if p.is_absolute() or map_path.startswith("~"):
        return f"{map_path!r} is absolute: give a file name inside map_dir (or start the node with allow_any_map_path:=true)"
    if ".." in p.parts:
        return f"{map_path!r} contains '..': give a file name inside map_dir"
    if map_path.endswith(("/", os.sep)) or p.name in ("", "."):
        return f"{map_path!r} names a folder, not a file"
    return None


def startup_map_location(map_dir: str, map_path: str, allow_any: bool) -> tuple[Path, str]:
    """``(map folder, map_path)`` the node runs with, from its start-up parameters.

    Start-up parameters come from whoever launches the node, so they are trusted: with an empty
    ``map_dir`` a non-empty ``map_path`` (absolute, or relative to the working directory, as 0.2
    took it) is split into its folder and file name. With ``map_dir`` given (or neither: the
    default :func:`default_map_dir`), ``map_path`` must be a name inside it.

    Raises:
        MapPathError: ``map_dir`` given and ``map_path`` not a plain name inside it (unless ``allow_any``).
    """
    if not map_dir and map_path and not allow_any:
        p = Path(map_path).expanduser().absolute()
        return Path(os.path.normpath(p.parent)), p.name
    folder = Path(map_dir).expanduser() if map_dir else default_map_dir()
    if not allow_any:
        err = check_map_name(map_path)
        if err:
            raise MapPathError(f"parameter map_path: {err}")
    return folder, map_path


def resolve_map_file(map_dir: str | os.PathLike, map_path: str, allow_any: bool = False) -> Path:
    """The file ``map_path`` names, checked to lie inside ``map_dir`` after resolving symlinks.

    With ``allow_any`` an absolute ``map_path`` is used as is and a relative one is taken
    relative to ``map_dir`` (no checks).

    Raises:
        MapPathError: empty, absolute, ``..``, or resolving (symlinks) outside ``map_dir``.
    """
    if not map_path:
        raise MapPathError("parameter map_path is empty: set it to a file name inside map_dir (ros2 param set <node> map_path map.safetensors)")
    folder = Path(map_dir).expanduser()
    if allow_any:
        return Path(map_path).expanduser() if PurePath(map_path).is_absolute() else folder / map_path
    err = check_map_name(map_path)
    if err:
        raise MapPathError(f"map_path: {err}")
    root = folder.resolve()
    target = (folder / map_path).resolve()
    if target != root and root not in target.parents:
        raise MapPathError(f"map_path {map_path!r} resolves to {target}, outside map_dir {root} (a symlink?)")
    if target == root:
        raise MapPathError(f"map_path {map_path!r} names map_dir itself, not a file")
    return target
