"""What library code (hwlink, processing, recorder, replay) never does, read from its source with ``ast``:

- read a clock: time enters as nanosecond integers on messages, and live code is given a clock object
  (``hwlink/clock.py``, the one module that reads the system's);
- draw from an unseeded random generator: every generator is built from a seed;
- print: it logs, and the command line (``rovlog``) prints (a module's own ``main``, run as
  ``python -m``, is a command line too);
- unpickle: nothing read from disk is a pickle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LIBRARY = ("hwlink", "processing", "recorder", "replay")
CLOCK_MODULE = Path("hwlink/clock.py")

CLOCK_CALLS = frozenset({
    "time.time", "time.time_ns", "time.monotonic", "time.monotonic_ns", "time.perf_counter",
    "time.perf_counter_ns", "time.process_time", "time.process_time_ns", "time.sleep",
    "datetime.now", "datetime.utcnow", "datetime.today", "date.today",
    "datetime.datetime.now", "datetime.datetime.utcnow", "datetime.datetime.today", "datetime.date.today",
})  # fmt: skip
UNSEEDED_ONLY_WITHOUT_ARGUMENTS = frozenset({"np.random.default_rng", "numpy.random.default_rng", "random.Random",
                                             "np.random.SeedSequence", "numpy.random.SeedSequence"})  # fmt: skip
GLOBAL_RNG_PREFIXES = ("random.", "np.random.", "numpy.random.")  # the module-level generators' functions
GLOBAL_RNG_ALLOWED = frozenset({"np.random.Generator", "numpy.random.Generator"}) | UNSEEDED_ONLY_WITHOUT_ARGUMENTS


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        inner = _dotted(node.value)
        return f"{inner}.{node.attr}" if inner else ""
    return ""


class _Finder(ast.NodeVisitor):
    def __init__(self, path: Path) -> None:
        self.path = path
        self.found: list[str] = []
        self._functions: list[str] = []

    def _say(self, node: ast.AST, what: str) -> None:
        self.found.append(f"{self.path}:{getattr(node, 'lineno', 0)}: {what}")

    def visit_FunctionDef(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        self._functions.append(node.name)
        self.generic_visit(node)
        self._functions.pop()

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if alias.name.split(".")[0] in ("pickle", "cPickle", "dill", "shelve"):
                self._say(node, f"imports {alias.name}")
        self.generic_visit(node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if (node.module or "").split(".")[0] in ("pickle", "dill", "shelve"):
            self._say(node, f"imports from {node.module}")
        if node.module == "time" and any(a.name != "struct_time" for a in node.names):
            self._say(node, "imports from time (call the clock it is given instead)")
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        name = _dotted(node.func)
        if name in CLOCK_CALLS and self.path != CLOCK_MODULE:
            self._say(node, f"reads the clock ({name})")
        elif name in UNSEEDED_ONLY_WITHOUT_ARGUMENTS:
            if not node.args and not node.keywords:
                self._say(node, f"an unseeded generator ({name}())")
        elif name.startswith(GLOBAL_RNG_PREFIXES) and name not in GLOBAL_RNG_ALLOWED:
            self._say(node, f"draws from a module-level random generator ({name})")
        elif name == "print" and "main" not in self._functions:
            self._say(node, "prints (log instead; the command line prints)")
        self.generic_visit(node)


def _problems(path: Path, relative_to: Path) -> list[str]:
    finder = _Finder(path.relative_to(relative_to))
    finder.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
    return finder.found


@pytest.mark.parametrize("package", LIBRARY)
def test_library_code_reads_no_clock_draws_nothing_unseeded_and_prints_nothing(package: str) -> None:
    modules = sorted((REPO / package).rglob("*.py"))
    assert modules
    found = [p for m in modules for p in _problems(m, REPO)]
    assert not found, "; ".join(found)


def test_the_finder_sees_each_kind(tmp_path: Path) -> None:
    (tmp_path / "m.py").write_text(
        "import time, pickle\nimport numpy as np\nimport random\n"
        "def f():\n"
        "    t = time.monotonic_ns()\n"
        "    g = np.random.default_rng()\n"
        "    h = np.random.default_rng(7)\n"  # (seeded: fine)
        "    x = np.random.normal()\n"
        "    y = random.random()\n"
        "    print(t)\n"
        "def main():\n"
        "    print('an entry point prints')\n",
        encoding="utf-8",
    )
    found = _problems(tmp_path / "m.py", tmp_path)
    assert [f.split(": ", 1)[1] for f in found] == [
        "imports pickle",
        "reads the clock (time.monotonic_ns)",
        "an unseeded generator (np.random.default_rng())",
        "draws from a module-level random generator (np.random.normal)",
        "draws from a module-level random generator (random.random)",
        "prints (log instead; the command line prints)",
    ]
