"""Docs that stay true: README.md and docs/*.md against the code (issue 26).

Every relative link and anchor resolves, every ``tgsformer <subcommand>`` / ``make <target>`` /
mapper parameter named in code exists, and docs/node_reference.md is what
docs/gen_node_reference.py generates from the code now. Each check is also run on a broken copy
in ``tmp_path`` to show that it can fail.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import shutil
import sys
from pathlib import Path

import pytest
from _docs_check import command_problems, github_slug, link_problems

ROOT = Path(__file__).resolve().parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location("gen_node_reference", ROOT / "docs" / "gen_node_reference.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


gen = _generator()


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of what the checks read: the pages, their pictures, cli.py, params.py, the
    Makefile, the launch file and the node's sources."""
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    shutil.copytree(ROOT / "docs", tmp_path / "docs", ignore=shutil.ignore_patterns("__pycache__"))
    for rel in (
        "Makefile",
        "package.xml",
        "setup.py",
        "tgsformer_ros/cli.py",
        "tgsformer_ros/params.py",
        "config/fastdds_large_data.xml",
        *gen.NODE_SOURCES,
        gen.LAUNCH_FILE,
    ):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, tmp_path / rel)
    return tmp_path


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


# ------------------------------------------------------------------ links and anchors


def test_readme_and_docs_links_resolve():
    problems = link_problems(ROOT)
    assert not problems, "broken links in README.md / docs:\n" + "\n".join(problems)


@pytest.mark.parametrize(
    ("heading", "slug"),
    [
        ("Two commands", "two-commands"),
        ("venv (any Linux x86_64, Python 3.10 - 3.13, no ROS install needed)", "venv-any-linux-x86_64-python-310---313-no-ros-install-needed"),
        ("Nav2: `~/projected_map`", "nav2-projected_map"),
        ("The node under load (bench_node.py)", "the-node-under-load-bench_nodepy"),
        ("**Bold** and [a link](x.md)", "bold-and-a-link"),
    ],
)
def test_github_slug(heading, slug):
    assert github_slug(heading) == slug


def test_link_check_finds_a_missing_file_and_a_missing_anchor(tree: Path):
    assert link_problems(tree) == []
    with (tree / "README.md").open("a") as f:
        f.write("\nSee [gone](docs/no_such_page.md), [bad anchor](docs/install.md#no-such-heading) and [here](#nowhere).\n")
    _edit(tree / "docs" / "bags.md", "[training](training.md)", "[training](trainnig.md)")
    problems = "\n".join(link_problems(tree))
    assert "docs/no_such_page.md does not exist" in problems
    assert "#no-such-heading in install.md" in problems
    assert "#nowhere in README.md" in problems
    assert "docs/bags.md" in problems and "trainnig.md does not exist" in problems


def test_link_check_follows_a_renamed_heading(tree: Path):
    """Renaming a heading that another page links to breaks the link."""
    _edit(tree / "docs" / "robot_guide.md", "## What happens to each image", "## Per-image outcomes")
    problems = "\n".join(link_problems(tree))
    assert "#what-happens-to-each-image in robot_guide.md" in problems


# ------------------------------------------------------------------ commands in code


def test_commands_in_code_exist():
    problems = command_problems(ROOT)
    assert not problems, "commands named in README.md / docs that do not exist:\n" + "\n".join(problems)


def test_command_check_finds_unknown_subcommands_targets_and_parameters(tree: Path):
    assert command_problems(tree) == []
    with (tree / "docs" / "bags.md").open("a") as f:
        f.write(
            "\n```bash\n.venv/bin/tgsformer frobnicate bags_out/x\nmake deploy TORCH=cpu\n"
            ".venv/bin/python -m tgsformer_ros.mapper --ros-args \\\n    -p no_such_param:=1 -p use_sim_time:=true\n"
            "ros2 launch tgsformer_ros mapper.launch.py no_such_arg:=x pose_source:=tf\n```\n"
        )
    _edit(tree / "README.md", "`make test`", "`make tests`")
    problems = "\n".join(command_problems(tree))
    assert "`tgsformer frobnicate` is no subcommand" in problems
    assert "`make deploy` is no target" in problems
    assert "README.md" in problems and "`make tests` is no target" in problems
    assert "`-p no_such_param:=` is no parameter" in problems and "`-p use_sim_time:=`" not in problems
    assert "`no_such_arg:=` is no argument of launch/mapper.launch.py" in problems and "`pose_source:=`" not in problems


def test_command_check_follows_the_cli_and_the_makefile(tree: Path):
    """Removing a subcommand from cli.py or a target from the Makefile breaks the pages naming it."""
    _edit(tree / "tgsformer_ros" / "cli.py", '    "doctor": (', '    "doctor_old": (')
    _edit(tree / "Makefile", "\nbench: venv", "\nbenchmark: venv")
    problems = "\n".join(command_problems(tree))
    assert "`tgsformer doctor` is no subcommand" in problems
    assert "`make bench` is no target" in problems


# ------------------------------------------------------------------ the generated node reference


def test_node_reference_is_current():
    problem = gen.check()
    assert problem is None, problem


def test_node_reference_covers_every_parameter_topic_and_service():
    from tgsformer_ros.params import MapperConfig

    page = (ROOT / "docs" / "node_reference.md").read_text()
    for f in MapperConfig.fields_meta():
        assert f"| `{f.name}` |" in page, f.name
    for _kind, name in gen.INTERFACE_DOCS:
        assert f"`{name}`" in page, name


def test_stale_node_reference_is_reported_with_the_command(tree: Path):
    page = tree / "docs" / "node_reference.md"
    assert gen.check(page) is None
    _edit(page, "| `queue_size` |", "| `queue_size_old` |")
    problem = gen.check(page)
    assert problem and "is stale" in problem and gen.COMMAND in problem


def test_a_new_parameter_makes_the_page_stale():
    from tgsformer_ros.params import MapperConfig, _p

    extra = dataclasses.make_dataclass(
        "Extra", [("brand_new_param_s", float, _p(1.0, "a parameter added without regenerating the page", None, False, (0.0, 2.0)))]
    )
    fields = [*MapperConfig.fields_meta(), *dataclasses.fields(extra)]
    assert "`brand_new_param_s`" in gen.render(fields=fields)
    problem = gen.check(fields=fields)
    assert problem and gen.COMMAND in problem and "brand_new_param_s" in problem


MAP_PUB = '        self.pub_map = self.create_publisher(PointCloud2, "~/map", LATCHED)\n'


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        pytest.param(  # a topic in the code without its row in INTERFACE_DOCS
            MAP_PUB,
            MAP_PUB + '        self.pub_objects = self.create_publisher(MarkerArray, "~/frobnicated", LATCHED)\n',
            r"INTERFACE_DOCS.*pub '~/frobnicated' \(tgsformer_ros/mapper.py:\d+\)",
            id="new-topic",
        ),
        pytest.param(  # a row in INTERFACE_DOCS whose service the node no longer creates
            '        self.create_service(Trigger, "~/reset", self._on_reset)\n', "", r"no longer creates: srv '~/reset'", id="removed-service"
        ),
        pytest.param(  # a parameter declared past params.py
            "        cfg = MapperConfig(**{",
            '        self.declare_parameter("sneaky", 1)\n        cfg = MapperConfig(**{',
            r"declares a parameter \('sneaky'\) outside MapperConfig",
            id="stray-declare",
        ),
    ],
)
def test_the_generator_refuses_code_it_cannot_describe(tree: Path, old: str, new: str, message: str):
    assert gen.render(tree) == gen.render()
    _edit(tree / "tgsformer_ros" / "mapper.py", old, new)
    with pytest.raises(gen.ReferenceError, match=message):
        gen.render(tree)
