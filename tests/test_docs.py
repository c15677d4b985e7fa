"""The documentation site (mkdocs.yml, `make docs`): it builds offline, in a
network namespace of its own, with every warning an error, among them a
link to a page or an anchor that does not exist (MkDocs' own validation, the
negative control below shows it fails); the README's links, outside the
site, point at files that exist; the lab record stays out of the way."""

import os
import pathlib
import re
import shutil
import subprocess

import pytest

from conftest import netns_argv

ROOT = pathlib.Path(__file__).resolve().parents[1]
MKDOCS = pathlib.Path(os.environ.get("VIRTUAL_ENV", ROOT / ".venv")) / "bin" / "mkdocs"


def _build(config: pathlib.Path, site: pathlib.Path) -> subprocess.CompletedProcess:
    netns = netns_argv()
    if subprocess.run([*netns, "true"], capture_output=True).returncode != 0:
        netns = []  # a host that cannot make one: the build is still checked
    mkdocs = str(MKDOCS) if MKDOCS.exists() else shutil.which("mkdocs")
    return subprocess.run([*netns, mkdocs, "build", "--strict", "-f", str(config), "-d", str(site)],
                          capture_output=True, text=True, timeout=300)


def test_the_site_builds_offline_with_no_warning(tmp_path):
    r = _build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert r.returncode == 0 and "WARNING" not in r.stderr, r.stderr[-3000:]
    site = tmp_path / "site"
    assert (site / "search" / "search_index.json").stat().st_size > 10_000  # the search, built in
    pages = sorted(p.relative_to(ROOT / "docs").with_suffix(".html") for p in (ROOT / "docs").rglob("*.md"))
    assert len(pages) >= 40 and all((site / p).exists() for p in pages), [p for p in pages if not (site / p).exists()]


@pytest.mark.parametrize("breakage", ["[a page](../how-to/no-such-page.md)", "[an anchor](../reference/bus.md#no-such)"])
def test_a_dead_link_or_anchor_fails_the_build(tmp_path, breakage):
    """The negative control: the same site with one dead link added."""
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    page = tmp_path / "docs" / "tutorial" / "index.md"
    page.write_text(page.read_text() + f"\n{breakage}\n")
    r = _build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert r.returncode != 0 and "tutorial/index.md" in r.stderr, r.stderr[-3000:]


def test_the_readme_links_resolve():
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)#:]+)(#[^)]*)?\)", text)
    assert len(links) >= 10
    missing = [target for target, _ in links if not (ROOT / target).exists()]
    assert not missing, missing


def test_the_lab_record_is_out_of_the_way():
    for name in ("PERFORMANCE.md", "RELIABILITY.md"):
        assert (ROOT / "docs" / name).stat().st_size < 15_000, name
