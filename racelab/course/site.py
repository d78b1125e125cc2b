"""The course as a static web site (`python -m racelab site --out DIR`): the README as its home page, the
chapter notebooks as committed (no outputs), each chapter's results page and the reference pages, built
by MkDocs with mkdocs-jupyter.

The pages keep their places in the repository (``docs/``, ``notebooks/``, ``data/figures/``,
``data/results/``; the README becomes ``index.md``), so every relative link and image the repository has
resolves on the site too; the build is strict, so a broken one is an error naming the page.
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from racelab.paths import REPO_DIR

SOURCES = ("docs", "notebooks", "data/figures", "data/results")
REFERENCE_PAGES = (("The simulator", "docs/simulator.md"), ("Classical control", "docs/controllers.md"),
                   ("The agents", "docs/agents.md"), ("References", "docs/references.md"))


def navigation(root: Path) -> list:
    """The site's menu: home, the notebooks in order, the results pages, the reference pages."""
    notebooks = sorted(p.relative_to(root).as_posix() for p in (root / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    results = sorted(p.relative_to(root).as_posix() for p in (root / "docs").glob("chapter[0-9][0-9].md"))
    return [{"Home": "index.md"},
            {"Chapters": [{Path(n).stem.replace("_", " "): n} for n in notebooks]},
            {"Results": [{f"Chapter {Path(r).stem[-2:]}": r} for r in results]},
            {"Reference": [{title: page} for title, page in REFERENCE_PAGES if (root / page).exists()]}]


def assemble(root: Path) -> Path:
    """The site's sources under ``root``, laid out as in the repository; returns the MkDocs config file."""
    import yaml

    root.mkdir(parents=True, exist_ok=True)
    shutil.copy(REPO_DIR / "README.md", root / "index.md")
    for source in SOURCES:
        shutil.copytree(REPO_DIR / source, root / source, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns(".ipynb_checkpoints", "*.json"))
    config = {"site_name": "racelab: reinforcement learning for autonomous racing", "docs_dir": str(root),
              "use_directory_urls": False,  # page.html, not page/: the site opens from the file system as well
              "theme": {"name": "material"}, "nav": navigation(root),
              "plugins": ["search", {"mkdocs-jupyter": {"execute": False, "include_source": True, "cache": False}}],
              "markdown_extensions": ["tables", "fenced_code"],
              "validation": {"links": {"not_found": "warn", "absolute_links": "warn", "unrecognized_links": "warn"},
                             "nav": {"omitted_files": "ignore", "not_found": "warn"}}}
    path = root.parent / "mkdocs.yml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def build(out: str | Path) -> Path:
    """Build the site into ``out`` (strict: a broken link or image fails naming the page); returns the
    path of its home page."""
    from mkdocs.commands.build import build as mkdocs_build
    from mkdocs.config import load_config

    out = Path(out).resolve()
    with tempfile.TemporaryDirectory(prefix="racelab-site-") as work:
        config_file = assemble(Path(work) / "src")
        config = load_config(config_file=str(config_file), site_dir=str(out), strict=True)
        mkdocs_build(config)
    return out / "index.html"
