"""The documentation stays in step with the code: the command reference with argparse, the
architecture diagram with the import graph, and every relative link with the files it names."""

from __future__ import annotations

import argparse
import importlib.util
import re
from pathlib import Path
from types import ModuleType

import pytest

from ecfleet.missions.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
COMMANDS = DOCS / "commands.md"
README = ROOT / "README.md"
PAGES = [README, ROOT / "CONTRIBUTING.md", ROOT / "CHANGELOG.md", *sorted(DOCS.glob("*.md"))]
HELP = {"-h", "--help"}
README_MAX_LINES = 250

Path_ = tuple[str, ...]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {
        flag
        for action in parser._actions
        if not isinstance(action, argparse._SubParsersAction)
        for flag in action.option_strings
    } - HELP


def _commands() -> dict[Path_, argparse.ArgumentParser]:
    """Every command path, ``()`` for ``ecfleet`` itself, with its parser."""
    found: dict[Path_, argparse.ArgumentParser] = {}

    def walk(path: Path_, parser: argparse.ArgumentParser) -> None:
        found[path] = parser
        for name, sub in _subparsers(parser).items():
            walk((*path, name), sub)

    walk((), build_parser())
    return found


COMMAND_TREE = _commands()
#: Commands that run something (no sub-commands of their own), e.g. ("mission", "run").
LEAVES = sorted(path for path, parser in COMMAND_TREE.items() if path and not _subparsers(parser))
#: Commands the reference gives a section: every leaf, and ecfleet itself (for --version).
DOCUMENTED = [(), *LEAVES]


def _name(path: Path_) -> str:
    return " ".join(("ecfleet", *path))


OPTION = re.compile(r"(?<![\w/-])(--?[A-Za-z][\w-]*)")
SPAN = re.compile(r"`([^`\n]+)`")
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.M | re.S)


def _fenced_commands(text: str) -> list[str]:
    """The command lines of the fenced blocks, continuation lines joined to the line they extend."""
    commands: list[str] = []
    for block in FENCE.findall(text):
        for line in block.splitlines():
            stripped = line.strip()
            if not stripped or stripped.startswith("#"):
                continue
            if commands and line[:1].isspace() and stripped[:1] in "[-":
                commands[-1] += " " + stripped
            else:
                commands.append(stripped)
    return commands


def _spans(text: str) -> list[str]:
    """Inline code spans outside fenced blocks, then the fenced blocks' command lines."""
    return SPAN.findall(FENCE.sub("", text)) + _fenced_commands(text)


def _resolve(span: str) -> tuple[Path_, str] | None:
    """``(command path, the rest)`` of a span that runs ``ecfleet``, else None."""
    words = span.split()
    if words[:1] == ["$"]:
        words = words[1:]
    if not words or not (words[0] == "ecfleet" or words[0].endswith("/ecfleet")):
        return None
    path: Path_ = ()
    rest = words[1:]
    while rest and rest[0] in _subparsers(COMMAND_TREE[path]):
        path = (*path, rest[0])
        rest = rest[1:]
    return path, " ".join(rest).split(" | ")[0]


def _sections() -> dict[str, str]:
    """``## `ecfleet ...` `` heading -> the section's text, from docs/commands.md."""
    text = COMMANDS.read_text(encoding="utf-8")
    parts = re.split(r"^## ", text, flags=re.M)
    sections: dict[str, str] = {}
    for part in parts[1:]:
        heading, _, body = part.partition("\n")
        match = re.fullmatch(r"`(ecfleet[^`]*)`", heading.strip())
        if match:
            sections[match.group(1)] = body
    return sections


def test_every_command_has_a_section_in_the_reference() -> None:
    sections = _sections()
    missing = [_name(path) for path in DOCUMENTED if _name(path) not in sections]
    assert not missing, f"docs/commands.md has no '## `COMMAND`' section for {missing}"
    known = {_name(path) for path in DOCUMENTED}
    stale = sorted(set(sections) - known)
    assert not stale, f"docs/commands.md has sections for commands that do not exist: {stale}"


@pytest.mark.parametrize("path", DOCUMENTED, ids=_name)
def test_the_reference_names_every_option(path: Path_) -> None:
    body = _sections().get(_name(path), "")
    missing = sorted(
        flag
        for flag in _options(COMMAND_TREE[path])
        if not re.search("`" + re.escape(flag) + r"(?![\w-])", body)
    )
    assert not missing, f"the '{_name(path)}' section of docs/commands.md never names {missing}"


@pytest.mark.parametrize("path", DOCUMENTED, ids=_name)
def test_the_reference_names_no_option_the_command_lacks(path: Path_) -> None:
    """In a command's section, bare options (in text or in a span of their own) are its options."""
    body = _sections().get(_name(path), "")
    valid = _options(COMMAND_TREE[path]) | HELP
    named: set[str] = set()
    for span in _spans(body):
        if _resolve(span) is None and span.startswith("-"):
            named.update(OPTION.findall(span))
    plain = SPAN.sub("", FENCE.sub("", body))
    named.update(OPTION.findall(plain))
    unknown = sorted(named - valid)
    assert not unknown, (
        f"the '{_name(path)}' section names options '{_name(path)}' lacks: {unknown}"
    )


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_ecfleet_command_line_in_the_docs_exists(page: Path) -> None:
    """Every `ecfleet ...` written anywhere names a real command and only its options."""
    problems: list[str] = []
    for span in _spans(page.read_text(encoding="utf-8")):
        resolved = _resolve(span)
        if resolved is None:
            continue
        path, rest = resolved
        words = rest.split()
        if words and re.fullmatch(r"[a-z]+", words[0]) and _subparsers(COMMAND_TREE[path]):
            problems.append(f"{span!r}: '{_name(path)}' has no sub-command '{words[0]}'")
        unknown = sorted(set(OPTION.findall(rest)) - _options(COMMAND_TREE[path]) - HELP)
        if unknown:
            problems.append(f"{span!r}: '{_name(path)}' has no option {unknown}")
    assert not problems, "\n".join(problems)


def test_the_readme_lists_every_command_once() -> None:
    rows = [
        line
        for line in README.read_text(encoding="utf-8").splitlines()
        if line.startswith("| `ecfleet")
    ]
    named = [re.match(r"\| `([^`]+)`", row).group(1) for row in rows]  # type: ignore[union-attr]
    wanted = sorted(_name(path) for path in LEAVES)
    assert sorted(named) == wanted, (
        "README.md's commands table must have one row per command: "
        f"missing {sorted(set(wanted) - set(named))}, extra or repeated "
        f"{sorted(n for n in named if named.count(n) > 1 or n not in wanted)}"
    )


def test_the_readme_reads_in_five_minutes() -> None:
    lines = len(README.read_text(encoding="utf-8").splitlines())
    assert lines < README_MAX_LINES, (
        f"README.md has {lines} lines; keep it under {README_MAX_LINES} and move reference "
        "material into docs/"
    )


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = heading.strip().lower().replace("`", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.+)$", text, re.M)}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page: Path) -> None:
    broken: list[str] = []
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target):
            continue
        file, _, anchor = target.partition("#")
        linked = (page.parent / file).resolve() if file else page
        if not linked.exists():
            broken.append(f"{target}: no file {linked.relative_to(ROOT)}")
        elif anchor and linked.suffix == ".md" and anchor not in _anchors(linked):
            broken.append(f"{target}: no heading with anchor #{anchor}")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


def _import_graph() -> ModuleType:
    spec = importlib.util.spec_from_file_location("docs_import_graph", DOCS / "import_graph.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_architecture_diagram_is_the_import_graph() -> None:
    graph = _import_graph()
    current = graph.DOCUMENT.read_text(encoding="utf-8")
    wanted = graph.render(current, graph.mermaid(graph.edges()))
    assert wanted == current, (
        "docs/architecture.md's import graph differs from the code's imports: "
        f"run `{graph.REGENERATE}` and commit docs/architecture.md"
    )
