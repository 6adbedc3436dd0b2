"""Write ``docs/node_reference.md`` from the code: every topic, service and parameter of the mapper.

    .venv/bin/python docs/gen_node_reference.py           # rewrite docs/node_reference.md
    .venv/bin/python docs/gen_node_reference.py --check   # exit 1 when the page is stale

Where each part comes from:

- **parameters**: every field of :class:`tgsformer_ros.params.MapperConfig`, through the same
  :func:`~tgsformer_ros.params.descriptor_for` the node passes to ``declare_parameter`` (so the
  description, the read-only flag and the range are what ``ros2 param describe`` shows); the type
  and default from the field's default, the choices from the field's check. The node's source
  (``tgsformer_ros/mapper.py``) is read too: a ``declare_parameter`` call other than the one over
  ``MapperConfig.fields_meta()`` is an error here, so no parameter can be declared past this page.
- **topics and services**: read from the node's source with :mod:`ast` (no node is started): every
  ``create_publisher`` / ``create_subscription`` / ``self._sub`` / ``create_service`` call in
  ``tgsformer_ros/mapper.py`` and ``tgsformer_ros/tf_buffer.py``, with its message type (resolved
  through the module's imports) and QoS (resolved through the module's ``QoSProfile`` constants).
  What each one means and when it exists is the table :data:`INTERFACE_DOCS` below: a topic in the
  code without a row there, or a row without its topic, is an error naming both.
- **launch arguments**: the ``args`` dict of ``launch/mapper.launch.py``.

``tests/test_docs.py`` runs :func:`check` in ``make test``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
PAGE = ROOT / "docs" / "node_reference.md"
COMMAND = ".venv/bin/python docs/gen_node_reference.py"
NODE_SOURCES = ("tgsformer_ros/mapper.py", "tgsformer_ros/tf_buffer.py")
LAUNCH_FILE = "launch/mapper.launch.py"

# (kind, name) -> (when it exists, what it is). ``kind`` is sub / pub / srv; ``name`` as the code
# writes it (relative names are remapped with -r; ``~/`` is inside the node's namespace).
INTERFACE_DOCS: dict[tuple[str, str], tuple[str, str]] = {
    ("sub", "image"): ("`image_transport:=raw` (default)", "colour image (rgb8 / bgr8 / rgba8 / bgra8 / mono8)"),
    ("sub", "image/compressed"): ("`image_transport:=compressed`", "colour as image_transport publishes it (JPEG / PNG), decoded on arrival"),
    ("sub", "depth"): (
        "`depth_transport:=raw` (default)",
        "depth, 16UC1 (mm) or 32FC1 (m): aligned to the colour image, or in its own optical frame with `depth/camera_info` (registered through TF, `depth_registration`); the `tiny` preset needs it",
    ),
    ("sub", "depth/camera_info"): ("always", "camera_info of `depth` (its K, size, distortion, frame): depth that differs from colour is registered to it (docs/scannet.md)"),
    ("sub", "depth/compressedDepth"): ("`depth_transport:=compressedDepth`", "image_transport's compressedDepth (PNG with its header), decoded on arrival"),
    ("sub", "camera_info"): ("always", "camera_info of `image`; its `P` is used (`intrinsics_source:=K` for `K`)"),
    ("sub", "pose"): ("`pose_source:=topic` (default)", "the camera pose (or a body pose composed with TF / `camera_extrinsic`); type per `pose_type`"),
    ("sub", "/tf"): ("`tf2_msgs` importable (with `tf2_ros`: its own listener)", "dynamic transforms, kept `tf_cache_s`"),
    ("sub", "/tf_static"): ("`tf2_msgs` importable (with `tf2_ros`: its own listener)", "static transforms (late joiners get them all)"),
    ("pub", "~/occupancy"): (
        "each mapped frame",
        "occupied voxels (x, y, z, rgb, label, confidence) of the frame's local 4.8 x 4.8 x 2.88 m box, per mapped frame",
    ),
    ("pub", "~/map"): ("at start, every `map_publish_period_s` (0: never again) and after `~/reset`", "the whole global map (latched snapshot)"),
    ("pub", "~/map_markers"): (
        "with `~/map`, while `publish_markers` (default on)",
        "one CUBE_LIST per (block, class), stable ids, changed ones only; all every `map_markers_full_period_s`",
    ),
    ("pub", "~/map_updates"): ("with `~/map`", "only the blocks changed since the previous publish: a clear point per block, then its voxels"),
    ("pub", "diagnostics_topic"): ("every `diagnostics_period_s`", "one status `<node>: mapping`: level, counters, latency, memory"),
    ("pub", "~/projected_map"): (
        "with `~/map`, while `publish_projected_map` (default on)",
        "2D occupancy for Nav2 (occupied / free / unknown) in `map_frame`",
    ),
    ("pub", "~/objects"): (
        "vision_msgs and tgsformer_interfaces importable (`make venv` builds both); with `~/map` when the objects changed, while `publish_objects`",
        "vision_msgs/Detection3DArray: one detection per object (class name, mean probability, oriented box, stable id); see docs/objects.md",
    ),
    ("pub", "~/object_markers"): ("with `~/objects`", "a box and a text label per object (marker id = object id), DELETE for vanished objects"),
    ("srv", "~/find_objects"): ("vision_msgs and tgsformer_interfaces importable", "objects of a class, optionally within a radius of a point, nearest first (tgsformer_interfaces/FindObjects)"),
    ("pub", "~/projected_map_updates"): ("with `~/projected_map`", "the window of `~/projected_map` that changed since the last publish"),
    ("pub", "~/gaussians"): ("from the first time `publish_gaussians` is on", "ellipsoids of the current frame's Gaussians"),
    ("srv", "~/reset"): ("always", "clear the map, the 2D free space, the pose gate and the diagnostics window, then publish the empty map"),
    ("srv", "~/save_map"): ("always", "write `map_path` inside `map_dir` atomically, with a sha256 checksum that loading verifies"),
}

# QoS objects that are not module-level QoSProfile(...) constants.
LOCAL_QOS = {"qos": "per `sensor_qos`: sensor_data (best effort, volatile, depth 5) or reliable (depth 10)"}
# message types chosen at run time: the name in the code -> the parameter that picks among a dict's values
TYPE_CHOICES = {"POSE_MSG_TYPES": "pose_type"}
ROS_TYPE = {bool: "bool", int: "integer", float: "double", str: "string"}


class ReferenceError(RuntimeError):
    """The code and :data:`INTERFACE_DOCS` disagree, or a parameter is declared past params.py."""


@dataclasses.dataclass(frozen=True)
class Interface:
    kind: str  # sub | pub | srv
    name: str  # as the code writes it ("~/map") or, for a name from a parameter, that parameter
    msg_type: str  # "sensor_msgs/msg/Image", or several joined with " | "
    qos: str
    source: str  # "tgsformer_ros/mapper.py:438"
    name_from_param: bool = False


# ------------------------------------------------------------------ reading the code


def _imports(tree: ast.Module) -> dict[str, str]:
    """``Image`` -> ``sensor_msgs/msg/Image`` for every ``from pkg.msg|srv import Name``."""
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[-1] in ("msg", "srv"):
            for a in node.names:
                out[a.asname or a.name] = node.module.replace(".", "/") + "/" + a.name
    return out


def _qos_constants(tree: ast.Module) -> dict[str, str]:
    """``LATCHED`` -> ``reliable, transient_local, keep_last 1`` from ``NAME = QoSProfile(...)``."""
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call) and getattr(node.value.func, "id", "") == "QoSProfile":
            kw = {k.arg: k.value for k in node.value.keywords}
            parts = []
            for key in ("reliability", "durability"):
                if key in kw and isinstance(kw[key], ast.Attribute):
                    parts.append(kw[key].attr.lower())
            if "durability" not in kw:
                parts.append("volatile")
            if "depth" in kw and isinstance(kw["depth"], ast.Constant):
                parts.append(f"depth {kw['depth'].value}")
            for t in node.targets:
                if isinstance(t, ast.Name):
                    out[t.id] = ", ".join(parts)
    return out


def _dicts_of_names(tree: ast.Module) -> dict[str, list[str]]:
    """Module-level ``NAME = {"key": Type, ...}`` -> the value names."""
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict):
            vals = [v.id for v in node.value.values if isinstance(v, ast.Name)]
            if vals and len(vals) == len(node.value.values):
                out[node.targets[0].id] = vals
    return out


def _type_name(node: ast.expr, imports: dict[str, str], dicts: dict[str, list[str]], where: str) -> str:
    if isinstance(node, ast.Name) and node.id in imports:
        return imports[node.id]
    if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id in TYPE_CHOICES:
        return " \\| ".join(imports[n] for n in dicts[node.value.id])
    raise ReferenceError(f"{where}: cannot tell the message type of {ast.unparse(node)!r}: import it by name from a msg / srv module")


def _topic_name(node: ast.expr, where: str) -> tuple[str, bool]:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value, False
    if isinstance(node, ast.Attribute) and ast.unparse(node.value) == "self.cfg":
        return node.attr, True
    raise ReferenceError(f"{where}: the topic name {ast.unparse(node)!r} is neither a literal nor a parameter (self.cfg.<name>)")


def scan_interfaces(root: Path = ROOT, sources: tuple[str, ...] = NODE_SOURCES) -> list[Interface]:
    """Every topic and service the node's source creates, in source order."""
    found: list[Interface] = []
    for rel in sources:
        tree = ast.parse((root / rel).read_text(), filename=rel)
        imports, qos_consts, dicts = _imports(tree), _qos_constants(tree), _dicts_of_names(tree)
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            fn, where = node.func.attr, f"{rel}:{node.lineno}"
            if fn in ("create_publisher", "create_subscription"):
                type_arg, name_arg, qos_arg = node.args[0], node.args[1], node.args[3 if fn == "create_subscription" else 2]
                if isinstance(name_arg, ast.Name):
                    continue  # the generic call inside MapperNode._sub: its callers are read below
                kind = "pub" if fn == "create_publisher" else "sub"
            elif fn == "_sub":
                name_arg, type_arg, qos_arg, kind = node.args[0], node.args[1], node.args[3], "sub"
            elif fn == "create_service":
                name_arg, type_arg, qos_arg, kind = node.args[1], node.args[0], None, "srv"
            else:
                continue
            name, from_param = _topic_name(name_arg, where)
            if qos_arg is None:
                qos = "services' default"
            elif isinstance(qos_arg, ast.Name) and qos_arg.id in qos_consts:
                qos = qos_consts[qos_arg.id]
            elif isinstance(qos_arg, ast.Name) and qos_arg.id in LOCAL_QOS:
                qos = LOCAL_QOS[qos_arg.id]
            else:
                raise ReferenceError(f"{where}: cannot tell the QoS {ast.unparse(qos_arg)!r}: use a module-level QoSProfile constant")
            found.append(Interface(kind, name, _type_name(type_arg, imports, dicts, where), qos, where, from_param))
    found.sort(key=lambda i: ({"sub": 0, "pub": 1, "srv": 2}[i.kind], int(i.source.rsplit(":", 1)[1]) + (10**6 if "tf_buffer" in i.source else 0)))
    return found


def check_declarations(root: Path = ROOT, source: str = "tgsformer_ros/mapper.py") -> None:
    """Refuse a ``declare_parameter`` in the node other than the loop over ``MapperConfig``."""
    tree = ast.parse((root / source).read_text(), filename=source)
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in ("declare_parameter", "declare_parameters"):
            first = ast.unparse(node.args[0]) if node.args else ""
            if node.func.attr != "declare_parameter" or first != "f.name":
                raise ReferenceError(
                    f"{source}:{node.lineno} declares a parameter ({first or '?'}) outside MapperConfig: add it as a field of "
                    "tgsformer_ros/params.py (so it has a help text, a range and a row in docs/node_reference.md)"
                )


def launch_arguments(root: Path = ROOT) -> dict[str, str]:
    """``launch/mapper.launch.py``'s ``args`` dict: name -> default (as source text)."""
    tree = ast.parse((root / LAUNCH_FILE).read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict) and getattr(node.targets[0], "id", "") == "args":
            return {ast.literal_eval(k): (repr(v.value) if isinstance(v, ast.Constant) else "the package's " + "/".join(ast.literal_eval(e) for e in v.args[0].elts[1:]))
                    for k, v in zip(node.value.keys, node.value.values)}  # fmt: skip
    raise ReferenceError(f"{LAUNCH_FILE}: no `args = {{...}}` dict of launch arguments")


# ------------------------------------------------------------------ writing the page


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _num(x) -> str:
    """``1000000.0`` -> ``1000000``, ``0.05`` -> ``0.05`` (never an exponent for a whole number)."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _default(value) -> str:
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f"`'{value}'`"
    return f"`{_num(value)}`"


def _allowed(f: dataclasses.Field, desc) -> str:
    if desc.floating_point_range:
        r = desc.floating_point_range[0]
        return f"[{_num(r.from_value)}, {_num(r.to_value)}]"
    if desc.integer_range:
        r = desc.integer_range[0]
        return f"[{r.from_value}, {r.to_value}]"
    options = getattr(f.metadata.get("check"), "options", None)
    if options:
        return " \\| ".join(f"`{o}`" for o in options)
    return ""


def parameter_rows(fields: list[dataclasses.Field] | None = None) -> list[str]:
    from tgsformer_ros.params import MapperConfig, descriptor_for

    rows = ["| parameter | type | default | range / choices | change | meaning |", "|---|---|---|---|---|---|"]
    for f in fields if fields is not None else MapperConfig.fields_meta():
        desc = descriptor_for(f)  # exactly what the node declares
        change = "restart (read-only)" if desc.read_only else "at run time"
        rows.append(f"| `{f.name}` | {ROS_TYPE[type(f.default)]} | {_default(f.default)} | {_allowed(f, desc)} | {change} | {_cell(desc.description)} |")
    return rows


def interface_rows(interfaces: list[Interface], kind: str) -> list[str]:
    rows = ["| name | type | QoS | when | what it is |", "|---|---|---|---|---|"]
    if kind == "srv":
        rows = ["| name | type | when | what it does |", "|---|---|---|---|"]
    for i in (i for i in interfaces if i.kind == kind):
        when, what = INTERFACE_DOCS[(i.kind, i.name)]
        name = f"`{i.name}`" if not i.name_from_param else f"parameter `{i.name}` (default `{_param_default(i.name)}`)"
        types = " \\| ".join(f"`{t.strip()}`" for t in i.msg_type.split("\\|"))
        if kind == "srv":
            rows.append(f"| {name} | {types} | {when} | {what} |")
        else:
            rows.append(f"| {name} | {types} | {i.qos} | {when} | {what} |")
    return rows


def _param_default(name: str):
    from tgsformer_ros.params import MapperConfig

    return MapperConfig.__dataclass_fields__[name].default


def check_interface_docs(interfaces: list[Interface]) -> None:
    in_code = {(i.kind, i.name): i for i in interfaces}
    missing = [f"{k[0]} {k[1]!r} ({in_code[k].source})" for k in in_code if k not in INTERFACE_DOCS]
    gone = [f"{k[0]} {k[1]!r}" for k in INTERFACE_DOCS if k not in in_code]
    if missing:
        raise ReferenceError(f"topics / services in the code without a row in INTERFACE_DOCS of docs/gen_node_reference.py: {', '.join(missing)}")
    if gone:
        raise ReferenceError(f"INTERFACE_DOCS of docs/gen_node_reference.py describes what the node no longer creates: {', '.join(gone)}")


def render(root: Path = ROOT, fields: list[dataclasses.Field] | None = None, sources: tuple[str, ...] = NODE_SOURCES) -> str:
    """The page's text (raises :class:`ReferenceError` when code and descriptions disagree)."""
    check_declarations(root, sources[0])
    interfaces = scan_interfaces(root, sources)
    check_interface_docs(interfaces)
    launch = launch_arguments(root)
    out = [
        "# Node reference: `mapper`",
        "",
        f"<!-- Generated by docs/gen_node_reference.py from tgsformer_ros/params.py, {', '.join(sources)} and {LAUNCH_FILE}. -->",
        f"<!-- Do not edit: change the code, then run `{COMMAND}` (tests/test_docs.py fails while this page is stale). -->",
        "",
        "Every topic, service and parameter of the `mapper` node (`tgsformer_ros/mapper.py`), generated from",
        "the code. How to use them on a robot: the [robot guide](robot_guide.md); the counters in",
        "`/diagnostics`: [what happens to each image](robot_guide.md#what-happens-to-each-image) and",
        "[diagnostics](robot_guide.md#diagnostics). Back to the [README](../README.md).",
        "",
        "Relative names (`image`, `depth`, ...) are remapped with `-r name:=/topic`; `~/` names are in the",
        "node's namespace (`/mapper/map` for a node named `mapper`). Every output is in `map_frame` and",
        "stamped with its input's stamp.",
        "",
        "## Subscriptions",
        "",
        *interface_rows(interfaces, "sub"),
        "",
        "`/clock` is subscribed by rclpy itself when `use_sim_time` is true (replaying a bag).",
        "",
        "## Publications",
        "",
        *interface_rows(interfaces, "pub"),
        "",
        "## Services",
        "",
        *interface_rows(interfaces, "srv"),
        "",
        "## Parameters",
        "",
        "Declared from `tgsformer_ros.params.MapperConfig`, each with its description, read-only flag and",
        "range in its `ParameterDescriptor` (`ros2 param describe /mapper <name>` shows the same).",
        "Values outside the range, NaN / inf, the wrong type and read-only changes are refused with a",
        "reason; an integer is accepted for a double (`-p max_rate_hz:=5`). A bad value at start ends the",
        "node with `mapper: cannot start: parameter <name>: <reason>` (exit code 2).",
        "`config/mapper.yaml` lists every default (`python -m tgsformer_ros.params` regenerates it).",
        "",
        *parameter_rows(fields),
        "",
        "`use_sim_time` (bool, default `false`) is declared by rclpy: true takes the node's clock from `/clock`.",
        "",
        "## Launch arguments",
        "",
        f"`{LAUNCH_FILE}` (`ros2 launch tgsformer_ros mapper.launch.py name:=value`); other parameters go in",
        "`params_file`:",
        "",
        "| argument | default |",
        "|---|---|",
        *[f"| `{k}` | {_cell(v)} |" for k, v in launch.items()],
        "",
    ]
    return "\n".join(out)


def check(page: Path = PAGE, root: Path = ROOT, fields: list[dataclasses.Field] | None = None) -> str | None:
    """Why ``page`` differs from what the code generates now (None when it is current)."""
    want = render(root, fields)
    have = page.read_text() if page.exists() else ""
    if have == want:
        return None
    import difflib

    diff = "".join(list(difflib.unified_diff(have.splitlines(True), want.splitlines(True), str(page), "generated", n=0))[:40])
    return f"{page} is stale: regenerate it with `{COMMAND}` and commit it.\n{diff}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 when docs/node_reference.md is not what the code generates")
    args = p.parse_args(argv)
    if args.check:
        problem = check()
        print(problem or f"{PAGE.relative_to(ROOT)} is current")
        return 1 if problem else 0
    PAGE.write_text(render())
    print(f"wrote {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
