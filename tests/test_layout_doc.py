"""docs/layout.md names every module of the package, and every path it names exists."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYOUT = (ROOT / "docs" / "layout.md").read_text()
# Folders whose modules the page describes as a kind rather than one by one.
BY_KIND = {"saps_mjx/cli"}  # one module per command, named after it


def modules():
    for folder in ("saps_mjx", "scenes", "operators", "experiments"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT)
            if path.name in ("__init__.py", "__main__.py") or str(rel.parent) in BY_KIND:
                continue
            yield rel


def test_every_module_is_on_the_layout_page():
    missing = [str(rel) for rel in modules()
               if f"`{rel}`" not in LAYOUT and (rel.parent == pathlib.Path("saps_mjx") or f"`{rel.name}`" not in LAYOUT)]
    assert missing == [], f"add these to docs/layout.md: {missing}"


def test_every_path_on_the_layout_page_exists():
    named = re.findall(r"`((?:saps_mjx|scenes|operators|experiments|scripts|tests|docs)/[\w./*]*)`", LAYOUT)
    gone = [p for p in named if "*" not in p and not (ROOT / p).exists()]
    assert named and gone == []
