"""The user's guide and the pages under docs/ point at things that exist.

Links (with their #anchors) resolve, and every command-line option the docs name in code
spans is one some command of this repository takes, so a renamed option or a moved page
shows here rather than in a user's terminal.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SOURCE_FOLDERS = ("common", "services", "launcher", "tools", "benchmarks")

LINK = re.compile(r"\]\(([^)\s]+)\)")
CODE_SPAN = re.compile(r"`([^`\n]+)`")
OPTION = re.compile(r"(?<![\w-])--([a-z][a-z0-9-]*)")


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = page.read_text(encoding="utf-8")
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.+)$", text, flags=re.MULTILINE)}


def _resolves(page: Path, target: str) -> bool:
    if target.startswith(("http://", "https://", "mailto:")):
        return True
    path, _, anchor = target.partition("#")
    resolved = (page.parent / path) if path else page
    if not resolved.exists():
        return False
    return not anchor or resolved.suffix != ".md" or anchor in _anchors(resolved)


@pytest.fixture(scope="module")
def source_text() -> str:
    files = (p for folder in SOURCE_FOLDERS for p in (ROOT / folder).rglob("*.py"))
    return "\n".join(p.read_text(encoding="utf-8") for p in files)


def _is_option_of_some_command(name: str, source: str) -> bool:
    """An argparse flag spelt out, or a settings field (each becomes --its-name)."""
    if name == "help":
        return True
    for candidate in (name, name.removeprefix("no-")):
        if f'"--{candidate}"' in source:
            return True
        if re.search(rf"^\s+{candidate.replace('-', '_')}\s*:", source, flags=re.MULTILINE):
            return True
    return False


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page: Path) -> None:
    links = LINK.findall(page.read_text(encoding="utf-8"))
    broken = [target for target in links if not _resolves(page, target)]
    assert not broken, f"{page.name}: links to nothing: {broken}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_option_named_is_one_a_command_takes(page: Path, source_text: str) -> None:
    text = page.read_text(encoding="utf-8")
    spans = CODE_SPAN.findall(text) + re.findall(r"^```.*?^```", text, re.MULTILINE | re.DOTALL)
    named = {option for span in spans for option in OPTION.findall(span)}
    unknown = sorted(o for o in named if not _is_option_of_some_command(o, source_text))
    assert not unknown, f"{page.name} names options no command takes: {unknown}"


def test_the_slug_is_githubs() -> None:
    assert _slug("How far any monitor could go") == "how-far-any-monitor-could-go"
    assert _slug("Issue 4's goals, as measured here") == "issue-4s-goals-as-measured-here"
    assert _slug("Fail-safe: nothing published") == "fail-safe-nothing-published"
