"""The manuals and result pages: every link resolves inside the repository, to a page and a heading that exist;
the guide lists every learner setting with its default."""

import math
import re
from dataclasses import fields
from pathlib import Path

import pytest

from pitfleet.learn.config import LearnConfig

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _prose(text: str) -> str:
    """The text outside fenced code blocks."""
    return "\n".join(part for i, part in enumerate(re.split(r"^```.*$", text, flags=re.M)) if i % 2 == 0)


def anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a page (lower case, punctuation dropped, spaces to hyphens, repeats numbered)."""
    seen: dict[str, int] = {}
    out = set()
    for line in _prose(page.read_text(encoding="utf-8")).splitlines():
        match = re.match(r"#{1,6} +(.*)", line)
        if not match:
            continue
        slug = re.sub(r"[^\w\- ]", "", match.group(1).strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(page: Path) -> list[str]:
    return [m.group(1) for m in LINK.finditer(_prose(page.read_text(encoding="utf-8")))]


def test_the_pages_are_split_into_guide_and_results():
    names = {p.relative_to(ROOT).as_posix() for p in PAGES}
    for page in ("mines", "simulation", "env", "dispatchers", "learning", "gmm_qmix", "benchmarks", "limits"):
        assert f"docs/guide/{page}.md" in names, page
    for page in ("baselines", "learning", "gmm_qmix", "benchmarks"):
        assert f"docs/results/{page}.md" in names, page
    assert not list((ROOT / "docs").glob("*.md")), "a page outside docs/guide and docs/results"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_link_resolves_inside_the_repository(page):
    for link in links(page):
        if re.match(r"[a-z]+://", link):
            continue
        path, _, anchor = link.partition("#")
        target = (page.parent / path).resolve() if path else page
        assert target.is_relative_to(ROOT), f"{link}: outside the repository"
        assert target.exists(), f"{link}: no such file"
        if anchor:
            assert target.suffix == ".md", link
            assert anchor in anchors(target), f"{link}: no such heading in {target.name}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_page_is_a_lab_notebook(page):
    text = page.read_text(encoding="utf-8")
    for phrase in ("this session", "ad-hoc script", "(not kept)", "shared/"):
        assert phrase not in text, phrase
    assert not re.search(r"^#+ .*\bissue \d", text, flags=re.M | re.I), "a section titled by issue number"


def _toml(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    return repr(value)


def test_the_guide_lists_every_learner_setting_with_its_default():
    guide = (ROOT / "docs" / "guide" / "learning.md").read_text(encoding="utf-8")
    default = LearnConfig()
    for field in fields(LearnConfig):
        row = re.search(rf"^\| `{field.name}` \| ([^|]+) \|", guide, flags=re.M)
        assert row, f"{field.name} is not in the settings table"
        if field.name != "gmm_features":
            assert row.group(1).strip() == f"`{_toml(getattr(default, field.name))}`", field.name


def test_every_docs_path_in_the_code_exists():
    cited = re.compile(r"docs/[\w/]+\.md(?:#[\w-]+)?")
    files = [*(ROOT / "src").rglob("*.py"), *(ROOT / "benchmarks").glob("*.py"), *(ROOT / "scripts").glob("*.py"),
             *(ROOT / "tests").rglob("*.py")]
    found = 0
    for file in files:
        if file.name == "test_docs.py":
            continue
        for ref in cited.findall(file.read_text(encoding="utf-8")):
            found += 1
            path, _, anchor = ref.partition("#")
            assert (ROOT / path).is_file(), f"{file.name}: {ref}"
            assert not anchor or anchor in anchors(ROOT / path), f"{file.name}: {ref}"
    assert found >= 10
