"""The documentation builds with warnings as errors, has the pages the README links to, and no link of any built
page points at a missing page or anchor. With Chromium installed, the main pages also render to non-blank
screenshots (skipped otherwise; ``scripts/docs_screenshots.sh`` makes the full-page ones to look at)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

pytest.importorskip("sphinx", reason="the docs extra is not installed: pip install -e '.[docs]'")
pytest.importorskip("myst_parser", reason="the docs extra is not installed: pip install -e '.[docs]'")

ROOT = Path(__file__).resolve().parents[1]
#: The built pages (relative to the HTML root) that the README and the docs' index link to.
PAGES = [
    "index.html",
    "getting_started.html",
    "modules/symvd_sac.html",
    "modules/policies.html",
    "guide/environments.html",
    "guide/teachers.html",
    "guide/zoo.html",
    "guide/experiments.html",
    "guide/performance.html",
    "guide/conventions.html",
    "results/index.html",
    "results/seven_task.html",
    "results/teacher_bias.html",
    "results/orbit.html",
    "results/groups.html",
    "results/generalisation.html",
    "results/adaptive.html",
    "results/cpu_preset.html",
    "results/reference_budget.html",
    "api.html",
    "changelog.html",
    "contributing.html",
]
#: The pages the screenshots show (the issue's list: the index, SymVDSAC, environments, one results page).
SCREENSHOT_PAGES = ["index.html", "modules/symvd_sac.html", "guide/environments.html", "results/seven_task.html"]


def build_command(out: Path) -> list[str]:
    """The docs build of CI: ``python -m sphinx -W --keep-going -b html docs <out>``."""
    return [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(ROOT / "docs"), str(out)]


@pytest.fixture(scope="module")
def html(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("docs") / "html"
    result = subprocess.run(build_command(out), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"the docs build failed (warnings are errors):\n{result.stderr[-4000:]}"
    return out


class _Anchors(HTMLParser):
    """The ``id``/``name`` attributes of a page and the targets of its ``href``/``src`` attributes."""

    def __init__(self):
        super().__init__()
        self.ids: set[str] = set()
        self.links: list[str] = []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        for key in ("id", "name"):
            if attrs.get(key):
                self.ids.add(attrs[key])
        for key in ("href", "src"):
            if attrs.get(key):
                self.links.append(attrs[key])


def parse(page: Path) -> _Anchors:
    parser = _Anchors()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


def broken_links(root: Path) -> list[str]:
    """``page: link`` for every local link of the HTML pages under ``root`` whose file or anchor is missing."""
    pages = {page: parse(page) for page in root.rglob("*.html")}
    broken = []
    for page, parsed in pages.items():
        for link in parsed.links:
            parts = urlsplit(link)
            if parts.scheme or parts.netloc or link.startswith(("mailto:", "javascript:")):
                continue
            target = (page.parent / unquote(parts.path)).resolve() if parts.path else page.resolve()
            if not target.exists():
                broken.append(f"{page.relative_to(root)}: {link} (no such file)")
            elif parts.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else parse(target).ids
                if unquote(parts.fragment) not in ids:
                    broken.append(f"{page.relative_to(root)}: {link} (no such anchor)")
    return broken


def test_the_build_has_every_page(html):
    missing = [page for page in PAGES if not (html / page).is_file()]
    assert not missing, f"pages not built: {missing}"


def test_no_page_links_to_a_missing_page_or_anchor(html):
    assert not broken_links(html)


def test_the_link_check_finds_a_missing_anchor_and_a_missing_page(tmp_path):
    (tmp_path / "a.html").write_text('<h1 id="top">A</h1><a href="b.html#here">ok</a><a href="#top">ok</a>')
    (tmp_path / "b.html").write_text('<p id="here"></p><a href="a.html#gone">x</a><a href="c.html">y</a>')
    assert broken_links(tmp_path) == ["b.html: a.html#gone (no such anchor)", "b.html: c.html (no such file)"]


def test_symvdsac_page_has_sb3_contribs_sections_and_every_parameter(html):
    text = (html / "modules" / "symvd_sac.html").read_text(encoding="utf-8")
    for section in ("Notes", "Can I use?", "Example", "Results", "How to replicate", "Parameters"):
        assert f">{section}<" in text, section
    # SymVD's own parameters and SAC's, as sb3-contrib's TQC page lists them
    for parameter in ("lambda_max", "kd_deadband", "n_demo_episodes", "learning_rate", "gamma", "use_sde"):
        assert f"<strong>{parameter}</strong>" in text, parameter


def test_every_task_has_its_picture(html):
    text = (html / "guide" / "environments.html").read_text(encoding="utf-8")
    for task in ("block_pulling", "drawer_opening", "block_stacking", "block_reaching", "block_pushing"):
        assert f"{task}.png" in text
    assert "block_in_bowl.png" in text and "object_picking.png" in text


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (Debian: apt-get install chromium)")
@pytest.mark.parametrize("page", SCREENSHOT_PAGES)
def test_page_renders_in_headless_chromium(html, page, tmp_path):
    from PIL import Image

    png = tmp_path / "page.png"
    subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--window-size=1280,1600",
            f"--screenshot={png}",
            (html / page).as_uri(),
        ],
        capture_output=True,
        timeout=120,
        check=True,
    )
    image = Image.open(png).convert("L")
    low, high = image.getextrema()
    assert image.size == (1280, 1600) and high - low > 100, f"{page} rendered blank"
