"""The guide and docs point only at what exists: every relative link and anchor, every equation's function."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]*)(#[^)\s]*)?\)")


def _anchors(path: Path) -> set[str]:
    """Return the anchors of a Markdown file: GitHub's heading slugs and explicit ``<a id>``."""
    text = path.read_text()
    slugs = {re.sub(r"[^\w\- ]", "", h.lower()).strip().replace(" ", "-")
             for h in re.findall(r"^#+ (.+)$", text, re.M)}
    return slugs | set(re.findall(r'<a id="([^"]+)"', text))


def test_every_relative_link_and_anchor_resolves():
    broken = []
    for doc in DOCS:
        for m in LINK.finditer(doc.read_text()):
            target, anchor = m.group(1), m.group(2)
            if target.startswith(("http://", "https://", "mailto:")):
                continue
            path = (doc.parent / target) if target else doc
            if not path.exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target}")
            elif anchor and path.suffix == ".md" and anchor[1:] not in _anchors(path):
                broken.append(f"{doc.relative_to(ROOT)}: {target}{anchor}")
    assert not broken, broken


def _defined_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
    return names


def test_each_paper_equation_names_a_file_and_function_that_exist():
    rows = [line for line in (ROOT / "docs" / "algorithms.md").read_text().splitlines() if line.startswith("| eq")]
    assert len(rows) >= 15, "the table from each paper equation to its file and function"
    missing = []
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        files = [ROOT / "src" / f for f in re.findall(r"`([^`]+\.py)`", cells[2])]
        assert files, row
        names = set()
        for f in files:
            if not f.exists():
                missing.append(f"{cells[0]}: {f.relative_to(ROOT)}")
            else:
                names |= _defined_names(f)
        for name in re.findall(r"`([^`]+)`", cells[3]):
            leaf = name.split("(")[0].split(".")
            if not any(part in names for part in leaf):
                missing.append(f"{cells[0]}: {name}")
    assert not missing, missing
