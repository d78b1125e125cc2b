"""The course site (racelab.course.site): built strict from the README, the notebooks as committed and the
docs; a broken link fails the build naming the page; a real browser opens its home page and a chapter."""
import pytest

from racelab.course import site
from test_browser import CHROMIUM_ARGS, chromium  # noqa: F401 - the fixture


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return site.build(tmp_path_factory.mktemp("site") / "out")


@pytest.mark.timeout(300)
def test_the_site_has_every_chapter_notebook_and_results_page(built):
    root = built.parent
    assert "Chapters" in built.read_text() and "racelab" in built.read_text()
    for page in ("notebooks/00_simulator", "notebooks/08_sac_lambda", "docs/chapter04", "docs/references"):
        assert (root / f"{page}.html").stat().st_size > 5000, page
    chapter = (root / "notebooks" / "06_td3_lidar.html").read_text()
    assert "clipped_double_q_target" in chapter  # the notebook's code is on the page, without outputs


@pytest.mark.timeout(300)
def test_a_broken_link_fails_the_build_naming_the_page(tmp_path, caplog):
    import shutil

    import yaml
    from mkdocs.commands.build import build
    from mkdocs.config import load_config
    from mkdocs.exceptions import Abort

    config = site.assemble(tmp_path / "src")
    # The site's own configuration without its notebooks (their conversion is most of a build's time, and
    # the module's fixture builds them): the markdown pages and the strict link checks as they are.
    settings = yaml.safe_load(config.read_text())
    settings["nav"] = [entry for entry in settings["nav"] if "Chapters" not in entry]
    settings["plugins"] = [p for p in settings["plugins"] if p == "search"]
    shutil.rmtree(tmp_path / "src" / "notebooks")
    config.write_text(yaml.safe_dump(settings, sort_keys=False))
    build(load_config(config_file=str(config), site_dir=str(tmp_path / "clean"), strict=True))  # builds as it is
    with open(tmp_path / "src" / "docs" / "agents.md", "a") as page:
        page.write("\n[gone](no_such_page.md)\n")
    with pytest.raises(Abort, match="warning"):
        build(load_config(config_file=str(config), site_dir=str(tmp_path / "out"), strict=True))
    assert "docs/agents.md" in caplog.text and "no_such_page.md" in caplog.text


@pytest.mark.browser
@pytest.mark.timeout(300)
def test_a_browser_opens_the_site_and_a_chapter(built, chromium):  # noqa: F811 - the fixture
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page()
            page.goto(built.as_uri())
            assert "racelab" in page.title()
            page.locator("article a[href$='docs/chapter06.html']").first.click()  # the README's chapters table
            page.wait_for_load_state()
            assert page.url.endswith("docs/chapter06.html") and "TD3" in page.content()
            page.goto((built.parent / "notebooks" / "06_td3_lidar.html").as_uri())
            assert "clipped_double_q_target" in page.content()
        finally:
            browser.close()
