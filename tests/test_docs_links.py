"""Every relative link and image in README.md and docs/ names a file that exists, and every
#anchor a heading of the page it points to (GitHub's heading slugs); and no linked file is one
git ignores, which exists here but not in a clean clone."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")
FENCED = re.compile(r"```.*?```", re.S)
CODE = re.compile(r"```.*?```|`[^`\n]*`", re.S)  # links inside code are not links


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", "")).replace(" ", "-")


def ignored_by_git(paths: list[Path]) -> list[Path]:
    """The untracked paths git ignores; none when this is not a git checkout."""
    if not paths or shutil.which("git") is None or not (ROOT / ".git").exists():
        return []
    out = subprocess.run(
        ["git", "check-ignore", "--stdin"],
        input="\n".join(str(p) for p in paths), cwd=ROOT, capture_output=True, text=True,
    )
    return [Path(line) for line in out.stdout.splitlines() if line]


def anchors(page: Path) -> set[str]:
    return {slug(m.group(1)) for m in re.finditer(r"^#+ (.*)$", FENCED.sub("", page.read_text()), re.M)}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    broken = []
    for target in LINK.findall(CODE.sub("", page.read_text())):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(target)
    assert not broken, broken


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_linked_files_are_not_git_ignored(page):
    linked = []
    for target in LINK.findall(CODE.sub("", page.read_text())):
        path = target.partition("#")[0]
        if path and not re.match(r"[a-z]+:", target):
            dest = (page.parent / path).resolve()
            if dest.is_relative_to(ROOT):
                linked.append(dest)
    missing = [str(p.relative_to(ROOT)) for p in ignored_by_git(linked)]
    assert not missing, f"linked but git-ignored, so a clean clone lacks them: {missing}"
