"""The packages' layering: hwlink and processing import nothing of ours; recorder builds on them; replay on
all three; the command line (rovlog) on everything. No package imports one above it, so there is no circle.

Every import statement of every module is read (``ast``, including imports inside functions and under
``TYPE_CHECKING``): a lazy import is still a dependency."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

ALLOWED: dict[str, frozenset[str]] = {
    "hwlink": frozenset(),
    "processing": frozenset(),
    "recorder": frozenset({"hwlink", "processing"}),
    "replay": frozenset({"hwlink", "processing", "recorder"}),
    "rovlog": frozenset({"hwlink", "processing", "recorder", "replay"}),
}
"""Each package of ours and the packages of ours it may import."""


def _imported_packages(path: Path) -> set[tuple[str, int]]:
    """The top-level packages of ours that the module imports, each with the first line that does."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: dict[str, int] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: a relative import (the packages use absolute ones)"
            names = [node.module or ""]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            if top in ALLOWED:
                found.setdefault(top, node.lineno)
    return set(found.items())


def _modules(package: str) -> list[Path]:
    return sorted((REPO / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_the_layers_below_it(package: str) -> None:
    modules = _modules(package)
    assert modules, f"no modules found under {REPO / package}"
    wrong = [
        f"{path.relative_to(REPO)}:{line} imports {imported}"
        for path in modules
        for imported, line in sorted(_imported_packages(path))
        if imported != package and imported not in ALLOWED[package]
    ]
    assert not wrong, f"{package} may import only {sorted(ALLOWED[package]) or 'nothing of ours'}: " + "; ".join(wrong)


def test_the_allowed_table_has_no_circle() -> None:
    # a package's allowed imports, followed to the end, never lead back to it
    def below(package: str, seen: frozenset[str]) -> None:
        for dep in ALLOWED[package]:
            assert dep not in seen, f"a circle through {dep}"
            below(dep, seen | {dep})

    for package in ALLOWED:
        below(package, frozenset({package}))


def test_the_reader_sees_every_kind_of_import(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text(
        "import numpy\nimport recorder.logformat as lf\nfrom replay import engine\n"
        "def f():\n    from rovlog.version import software_version\n"
        "if False:\n    import hwlink\n",
        encoding="utf-8",
    )
    assert {name for name, _ in _imported_packages(module)} == {"recorder", "replay", "rovlog", "hwlink"}
