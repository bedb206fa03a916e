"""The repository stands on its own: no reference to documents outside it, every cited
section of its own docs exists, and the README's environment table is the registry."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from rmp_gym.registry import ENVS

ROOT = Path(__file__).resolve().parents[1]
#: What a citation of a document outside the repository looks like (assembled from parts, so
#: that this file does not itself match what it looks for).
_OUTSIDE_PARTS = (
    ".." + "/shared",
    "shared/" + "reference",
    "DESIGN" + ".md",
    "DESIGN" + " §",
    "reference" + " sheet",
    "rmpflow-" + "reference",
    "robotarium" + ".md",
    "gymnasium-sb3" + ".md",
    "/" + "work/",
    "/" + "root/",
    "/" + "home/",
)
OUTSIDE = re.compile("|".join(re.escape(part) for part in _OUTSIDE_PARTS))
CITATION = re.compile(r"docs/(\w+)\.md`{0,2} §(\d+(?:\.\d+)?)")


def tracked_text_files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "*.py", "*.md", "*.toml", "*.txt", ".ci/*"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    files = [ROOT / f for f in out if (ROOT / f).is_file()]
    if not files:
        pytest.skip("not a git checkout")
    return files


def test_no_file_refers_to_documents_outside_the_repo():
    hits = [
        f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
        for path in tracked_text_files()
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if OUTSIDE.search(line)
    ]
    assert not hits, "references outside the repository:\n" + "\n".join(hits)


def headings(doc: Path) -> set[str]:
    """Section numbers of a Markdown file's headings ("## 3. …" → "3", "### 3.5 …" → "3.5")."""
    found = re.findall(r"^#{2,4} (\d+(?:\.\d+)?)[.\s(]", doc.read_text(encoding="utf-8"), re.M)
    return set(found)


def test_every_cited_section_of_the_docs_exists():
    missing = []
    for path in tracked_text_files():
        for doc, section in CITATION.findall(path.read_text(encoding="utf-8")):
            target = ROOT / "docs" / f"{doc}.md"
            if not target.exists() or section not in headings(target):
                missing.append(f"{path.relative_to(ROOT)} cites docs/{doc}.md §{section}")
    assert not missing, "\n".join(sorted(set(missing)))


def test_readme_env_table_lists_exactly_the_registered_ids():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    table_ids = set(re.findall(r"^\| `(rmp_gym/[\w-]+)` \|", readme, re.M))
    assert table_ids == {i for i in ENVS if i.startswith("rmp_gym/")}


def test_the_library_never_imports_the_application():
    """``rmp_gym/`` imports neither ``agents`` nor ``train`` (docs/design.md §2), at module
    level or inside a function."""
    import ast

    found = []
    for path in sorted((ROOT / "rmp_gym").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            found += [
                f"{path.relative_to(ROOT)}:{node.lineno} {n}"
                for n in names
                if n.split(".")[0] in ("agents", "train")
            ]
    assert not found, found
