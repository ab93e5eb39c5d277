"""The layout holds: packages import one way, and the repository stands alone.

Static checks of the source (every ``import`` statement, at any depth, parsed with ``ast``):
the library ``teleop`` never imports a process package; no two top-level packages import each
other; no two subpackages of ``teleop`` do; nothing refers to notes outside the repository.
"""

from __future__ import annotations

import ast
import itertools
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = {
    "teleop": REPO / "teleop",
    "plant_server": REPO / "plant_server",
    "teleop_operator": REPO / "operator" / "teleop_operator",
    "teleop_link": REPO / "link" / "teleop_link",
    "teleop_viewer": REPO / "viewer" / "teleop_viewer",
}
PROCESS_PACKAGES = set(PACKAGES) - {"teleop"}


def imported_modules(path: Path) -> set[str]:
    """Every absolute module name an ``import`` or ``from ... import`` in ``path`` names."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def imports_of(root: Path) -> set[str]:
    return set().union(*(imported_modules(p) for p in root.rglob("*.py")))


def top(name: str) -> str:
    return name.split(".")[0]


def test_the_parser_sees_imports_at_any_depth(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import a.b\nfrom c import d\ndef f():\n    from e.f import g\n")
    assert {"a.b", "c", "c.d", "e.f", "e.f.g"} <= imported_modules(f)


def test_the_library_imports_no_process_package():
    bad = sorted(m for m in imports_of(PACKAGES["teleop"]) if top(m) in PROCESS_PACKAGES)
    assert bad == [], f"teleop imports process packages: {bad}"


def test_no_two_top_level_packages_import_each_other():
    deps = {name: {top(m) for m in imports_of(root)} - {name} for name, root in PACKAGES.items()}
    mutual = [
        (a, b) for a, b in itertools.combinations(PACKAGES, 2) if b in deps[a] and a in deps[b]
    ]
    assert mutual == []


def test_no_two_library_subpackages_import_each_other():
    subs = {p.name: p for p in (REPO / "teleop").iterdir() if (p / "__init__.py").exists()}
    deps = {}
    for name, root in subs.items():
        mods = imports_of(root)
        deps[name] = {m.split(".")[1] for m in mods if m.startswith("teleop.") and "." in m} - {
            name
        }
    mutual = [(a, b) for a, b in itertools.combinations(subs, 2) if b in deps[a] and a in deps[b]]
    assert mutual == []


def test_the_repository_refers_to_nothing_outside_it():
    out = subprocess.run(
        ["git", "grep", "-nE", r"findings\.md|api_notes\.md|\.\./shared|prior_art\.md"],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 1, out.stdout  # git grep: 1 = no match
