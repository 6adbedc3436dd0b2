"""Checks that keep README.md and docs/*.md true (used by tests/test_docs.py).

Each check takes the repository root (a tmp copy in the negative tests) and returns a list of
problems, one sentence each, naming the file and line; an empty list means the pages are fine.

- :func:`link_problems`: every relative link / image and every ``#anchor`` resolves; anchors are
  made from headings with GitHub's rules (:func:`github_slug`).
- :func:`command_problems`: every ``tgsformer <subcommand>`` and ``make <target>`` in code (fenced
  blocks and inline spans) exists (``tgsformer_ros/cli.py``'s table, the Makefile's targets);
  every ``-p name:=`` given to the mapper and every ``name:=`` given to ``mapper.launch.py`` in a
  fenced block is one of its parameters / launch arguments.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
INLINE_CODE = re.compile(r"(`+)(.+?)\1")
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
TGSFORMER = re.compile(r"(?<![\w./-])(?:[\w.~/-]*/)?tgsformer[ \t]+([A-Za-z][\w-]*)")
MAKE = re.compile(r"(?<![\w./-])make[ \t]+((?:[A-Z_]+=\S*[ \t]+)*)([a-z][\w-]*)")
MAKE_TARGET = re.compile(r"^([A-Za-z0-9][\w.-]*)\s*:(?!=)")


@dataclass
class Page:
    path: Path
    rel: str
    lines: list[str]
    code: list[bool]  # per line: inside a fenced block (the fence lines included)


def pages(root: Path) -> list[Page]:
    files = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    out = []
    for f in files:
        if not f.exists():
            continue
        lines = f.read_text().splitlines()
        code, inside = [], False
        for line in lines:
            if FENCE.match(line):
                code.append(True)
                inside = not inside
            else:
                code.append(inside)
        out.append(Page(f, f.relative_to(root).as_posix(), lines, code))
    return out


def github_slug(text: str) -> str:
    """GitHub's heading anchor: the rendered text lower-cased, everything but letters, digits,
    ``_``, ``-`` and spaces removed, each space a ``-`` (no collapsing)."""
    text = INLINE_CODE.sub(lambda m: m.group(2), text)
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link's text
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML
    text = text.replace("**", "").replace("*", "")
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors(page: Page) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line, in_code in zip(page.lines, page.code):
        m = None if in_code else HEADING.match(line)
        if not m:
            continue
        slug = github_slug(m.group(2))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _prose(line: str) -> str:
    """The line without its inline code spans (a link inside backticks is no link)."""
    return INLINE_CODE.sub("", line)


def link_problems(root: Path) -> list[str]:
    all_pages = pages(root)
    by_path = {p.path.resolve(): p for p in all_pages}
    cache: dict[Path, set[str]] = {}

    def anchors_of(path: Path) -> set[str]:
        if path not in cache:
            page = by_path.get(path)
            if page is None:
                lines = path.read_text().splitlines()
                page = Page(path, path.name, lines, [False] * len(lines))
            cache[path] = anchors(page)
        return cache[path]

    problems = []
    for page in all_pages:
        for no, (line, in_code) in enumerate(zip(page.lines, page.code), 1):
            if in_code:
                continue
            for m in LINK.finditer(_prose(line)):
                target = m.group(1)
                if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
                    continue
                path_part, _, anchor = target.partition("#")
                dest = (page.path.parent / path_part).resolve() if path_part else page.path.resolve()
                where = f"{page.rel}:{no}: link {target!r}"
                if not dest.exists():
                    problems.append(f"{where}: {Path(path_part)} does not exist (relative to {page.rel})")
                elif anchor and dest.suffix == ".md" and anchor not in anchors_of(dest):
                    problems.append(f"{where}: no heading with the anchor #{anchor} in {dest.name}")
    return problems


# ------------------------------------------------------------------ commands


def cli_subcommands(root: Path) -> set[str]:
    tree = ast.parse((root / "tgsformer_ros" / "cli.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.AnnAssign | ast.Assign):
            target = node.target if isinstance(node, ast.AnnAssign) else node.targets[0]
            if getattr(target, "id", "") == "SUBCOMMANDS":
                return {ast.literal_eval(k) for k in node.value.keys}
    raise AssertionError("tgsformer_ros/cli.py has no SUBCOMMANDS table")


def make_targets(root: Path) -> set[str]:
    """The Makefile's rule names (not the lines of its ``define ... endef`` blocks)."""
    targets, in_define = set(), False
    for line in (root / "Makefile").read_text().splitlines():
        if line.startswith("define "):
            in_define = True
        elif line.startswith("endef"):
            in_define = False
        elif not in_define and (m := MAKE_TARGET.match(line)):
            targets.add(m.group(1))
    return targets


def node_parameters(root: Path) -> set[str]:
    tree = ast.parse((root / "tgsformer_ros" / "params.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == "MapperConfig":
            return {s.target.id for s in node.body if isinstance(s, ast.AnnAssign)} | {"use_sim_time"}
    raise AssertionError("tgsformer_ros/params.py has no MapperConfig")


def launch_arguments(root: Path) -> set[str]:
    tree = ast.parse((root / "launch" / "mapper.launch.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict) and getattr(node.targets[0], "id", "") == "args":
            return {ast.literal_eval(k) for k in node.value.keys}
    raise AssertionError("launch/mapper.launch.py has no args dict")


def _code_snippets(page: Page):
    """(line number, text) of code: whole commands of fenced blocks (backslash continuations
    joined, comments dropped) and inline code spans of prose lines."""
    pending, start = "", 0
    for no, (line, in_code) in enumerate(zip(page.lines, page.code), 1):
        if in_code and not FENCE.match(line):
            text = re.sub(r"(^|\s)#.*$", "", line)
            if not pending:
                start = no
            if text.rstrip().endswith("\\"):
                pending += text.rstrip()[:-1] + " "
                continue
            yield start, pending + text, True
            pending = ""
        elif not in_code:
            for m in INLINE_CODE.finditer(line):
                yield no, m.group(2), False


def command_problems(root: Path) -> list[str]:
    subs, targets = cli_subcommands(root), make_targets(root)
    params, launch_args = node_parameters(root), launch_arguments(root)
    problems = []
    for page in pages(root):
        for no, text, fenced in _code_snippets(page):
            where = f"{page.rel}:{no}"
            for m in TGSFORMER.finditer(text):
                if m.group(1) not in subs:
                    problems.append(f"{where}: `tgsformer {m.group(1)}` is no subcommand of tgsformer_ros/cli.py ({', '.join(sorted(subs))})")
            for m in MAKE.finditer(text):
                if m.group(2) not in targets:
                    problems.append(f"{where}: `make {m.group(2)}` is no target of the Makefile ({', '.join(sorted(targets))})")
            if not fenced:
                continue
            if re.search(r"tgsformer_ros[ .]mapper\b", text) and "mapper.launch.py" not in text:
                for m in re.finditer(r"(?<!\S)-p\s+([\w.]+):=", text):
                    if m.group(1) not in params:
                        problems.append(f"{where}: `-p {m.group(1)}:=` is no parameter of the mapper (tgsformer_ros/params.py)")
            if re.search(r"ros2 launch tgsformer_ros mapper\.launch\.py", text):
                for m in re.finditer(r"(?<!\S)([\w.]+):=", text):
                    if m.group(1) not in launch_args:
                        problems.append(f"{where}: `{m.group(1)}:=` is no argument of launch/mapper.launch.py ({', '.join(sorted(launch_args))})")
    return problems
