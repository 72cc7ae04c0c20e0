"""The documentation: generated references that match the schema and the parsers, a site that builds strictly, links
that resolve, and a README that stays short and opens with its two commands."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
LINK = re.compile(r"(?<!\!)\[[^\]]*\]\(([^)\s]+)\)|\!\[[^\]]*\]\(([^)\s]+)\)")


def _reference():
    spec = importlib.util.spec_from_file_location("docs_reference", ROOT / "tools" / "docs_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ref = _reference()


def _sections(page: str) -> dict[str, str]:
    """Heading text (without its { #id }) -> the Markdown under it, for the page's level-2 headings."""
    parts = re.split(r"^## (.+?)(?: \{ #[\w-]+ \})?$", page, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def test_every_schema_field_has_a_description():
    missing = [
        f"{header} {name}"
        for header, model in ref.sections()
        for name, info in model.model_fields.items()
        if not (info.description or "").strip()
    ]
    assert not missing, f"schema fields without description=: {missing}"


def test_scene_reference_lists_every_table_and_key():
    sections = _sections(ref.scene_reference())
    for header, model in ref.sections():
        title = "Top level" if header == "top level" else header
        assert title in sections, f"the scene reference has no section {title}"
        for name, info in model.model_fields.items():
            row = next((r for r in sections[title].splitlines() if r.startswith(f"| `{name}` |")), None)
            assert row is not None, f"the scene reference's {title} misses {name}"
            assert info.description.split("[")[0].strip().replace("|", "\\|") in row


def test_scene_reference_names_each_registered_method():
    from sphcloth import registry

    page = ref.scene_reference()
    for kind in registry.KINDS:
        for name, text in registry.describe(kind).items():
            assert f"`{name}`" in page and text in page, f"{kind} {name} is not on the scene reference"


def test_scene_reference_shows_a_whole_shipped_scene():
    from sphcloth.scene import shipped_scenes

    page = ref.scene_reference()
    example = page.split("```toml\n", 1)[1].split("```", 1)[0]
    shipped = shipped_scenes()[ref.EXAMPLE_SCENE].read_text().splitlines()
    assert [line.split("  #")[0].rstrip() for line in example.splitlines()] == [line.rstrip() for line in shipped]
    assert "# time step [s]" in example  # annotated from the schema


def test_cli_reference_lists_every_flag_of_every_subcommand():
    sections = _sections(ref.cli_reference())
    subcommands = ref.subcommands()
    assert set(subcommands) >= {"run", "view", "sweep", "scenes", "validate", "bench"}
    for name, parser in subcommands.items():
        text = sections.get(f"sphcloth {name}")
        assert text is not None, f"the command line reference has no section for {name}"
        for action in parser._actions:
            for flag in action.option_strings:
                if flag in ("-h", "--help"):
                    continue
                assert f"| `{flag}`" in text or f", {flag}`" in text, f"sphcloth {name} {flag} is not on the page"
            if not action.option_strings:
                assert f"| `{action.dest}` |" in text, f"sphcloth {name}'s argument {action.dest} is not on the page"


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]


def test_relative_links_in_the_markdown_resolve():
    generated = {DOCS / uri for uri in ref.PAGES}
    broken = []
    for path in _markdown_files():
        text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
        for match in LINK.finditer(text):
            target = (match.group(1) or match.group(2)).split("#", 1)[0]
            if not target or re.match(r"[a-z]+:", target):
                continue
            resolved = (path.parent / target).resolve()
            if not (resolved.exists() or resolved in generated):
                broken.append(f"{path.relative_to(ROOT)}: {target}")
    assert not broken, f"links to nothing: {broken}"


def test_docs_build_strictly(tmp_path):
    """``mkdocs build --strict``: every warning (a broken link or anchor, a page left out of the nav, a
    docstring mkdocstrings cannot read) fails the build."""
    if importlib.util.find_spec("mkdocs") is None:
        if os.environ.get("CI") == "true":
            pytest.fail('mkdocs is not installed: CI installs the docs extra (pip install -e ".[docs]")')
        pytest.skip('mkdocs is not installed (pip install -e ".[docs]")')
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "PYTHONPATH": str(ROOT / "src")}
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    site = tmp_path / "site"
    for page in ("index.html", "reference/scene/index.html", "reference/cli/index.html", "api/index.html"):
        assert (site / page).is_file(), f"the site has no {page}"
    _check_site_links(site)


def _check_site_links(site: Path):
    """Every internal href and src of the built site names a file of the site."""
    broken = []
    for page in site.rglob("*.html"):
        for target in re.findall(r'(?:href|src)="([^"#?]+)[^"]*"', page.read_text()):
            if re.match(r"[a-z]+:|//", target):
                continue
            resolved = (site / target.lstrip("/") if target.startswith("/") else page.parent / target).resolve()
            if resolved.is_dir():
                resolved = resolved / "index.html"
            if not resolved.exists():
                broken.append(f"{page.relative_to(site)}: {target}")
    assert not broken, f"internal links to nothing in the built site: {broken[:20]}"


def test_readme_is_short_and_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 150, "README.md is over 150 lines: move detail into docs/"
    blocks = re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    install, tests = blocks[0], blocks[1]
    assert "pip install" in install and "sphcloth run" in install, "the first code block installs and runs"
    assert "pytest" in tests, "the second code block runs the tests"
    assert text.index(install) < text.index(tests)
