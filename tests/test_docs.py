"""The README and the pages in docs/: every relative link and image points at a file of the repository."""
import re
from pathlib import Path

import pytest

from racelab.paths import REPO_DIR

PAGES = [REPO_DIR / "README.md", *sorted((REPO_DIR / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_resolves(page):
    targets = [t for t in LINK.findall(page.read_text()) if not re.match(r"[a-z]+:", t) and not t.startswith("#")]
    missing = [t for t in targets if not (page.parent / t.split("#")[0]).exists()]
    assert not missing, f"{page.relative_to(REPO_DIR)} links to missing files: {missing}"


def test_the_readme_is_short_and_links_every_chapter_page():
    text = (REPO_DIR / "README.md").read_text()
    assert len(text.splitlines()) <= 300
    assert all(f"](docs/chapter0{n}.md)" in text for n in "45678")
