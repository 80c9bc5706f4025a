"""Permanent checks on the shape of the repository (docs/design.md, "Layout rules").

Long because each rule comes with a second test that shows it can fail, on a small tree
built in a temporary folder, and the import graph it needs is built here from the sources.

(a) No import circle among the project's modules (``estimation``, ``server``,
    ``sessions``, ``web``). The graph is built with :mod:`ast` from every ``.py`` file, so
    nothing is imported to check it. These count as imports: ``import a.b``, ``from a
    import b`` (an edge to the submodule ``a.b`` when there is one, else to ``a``),
    relative imports, imports inside functions or under ``if TYPE_CHECKING:``, and
    ``importlib.import_module(...)`` / ``__import__(...)``: a string literal is resolved
    like an import; an f-string with a literal head (``f"server.cli.commands.{name}"``)
    counts as importing every module under that head; any other argument counts as
    importing every project module whose dotted name is a string constant of the module
    (the ``{"kalman": "estimation.kalman"}`` table such a call reads from). A circle is
    reported by its module names, ``a -> b -> c -> a``. The packages import downward
    only: ``estimation`` none of the others, ``sessions`` only ``estimation``.
(b) No module over :data:`MAX_LINES` lines unless its opening docstring has a line that
    starts with ``Long because`` and says why.
(c) No module names a path outside the repository: the thesis, its reference numbers
    and recordings, the shared design notes, ``../``-paths out of the checkout. Only
    ``tests/conftest.py`` may, since its fixtures are how tests reach the optional
    reference recordings (and skip without them).
(d) TARGET LAYOUT: the tests mirror the packages. Every folder under
    ``tests/`` that holds test modules is ``tests/`` itself (checks across packages, like
    this one), ``tests/browser`` (the dashboard in a real browser, across packages), or
    mirrors a package: ``tests/estimation/...``, ``tests/server/...``,
    ``tests/sessions/...``. Test modules carry no prefix repeating their folder
    (``test_est_``, ``test_live_``); ``__init__.py`` is where pytest needs it; the packages
    ship no test fixtures. These checks fail until the test folders are moved.
(e) One home per constant: the sample period, the load cell's calibration and the robot-id
    pattern are literals in one module each (:data:`HOMES`), imported by name elsewhere.
(f) Few modules side by side: at most :data:`MAX_TOP_MODULES` modules (``__init__.py``
    counted) directly in ``server/`` and in ``server/live/``. A folder with more is several
    concerns in one list; they go into sub-packages named for what they do (auth, HTTP
    hardening, the robot side, the Zenoh plumbing, the worker's frame path).
(g) No tracker citations: no tracked file (code, tests, docs, page scripts) cites an issue,
    item or finding by number. A reader of the repository has no tracker; a sentence says
    why in its own words.
"""

from __future__ import annotations

import ast
import re
import subprocess
import textwrap
from collections.abc import Iterable, Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
#: The project's Python packages (top-level folders with an ``__init__.py``).
PACKAGES = ("estimation", "server", "sessions", "web")
#: Folders never scanned.
SKIP_DIRS = {"__pycache__", "node_modules", "vendor", ".venv", ".git"}
#: Longest module without a reason in its docstring.
MAX_LINES = 500
#: A docstring line starting with this says why a module is longer (check (b)).
LONG_MARKER = "Long because"
#: Most modules directly in these folders (check (f)).
MAX_TOP_MODULES = {"server": 5, "server/live": 10}
#: Test folders that mirror no package (check (d)).
SPECIAL_TEST_DIRS = {"browser"}


# --- files and module names ----------------------------------------------------------------

def _walk(folder: Path, pattern: str) -> Iterator[Path]:
    for path in sorted(folder.rglob(pattern)):
        if not SKIP_DIRS.intersection(path.relative_to(folder).parts):
            yield path


def package_files(root: Path, packages: Iterable[str]) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under the packages."""
    out: dict[str, Path] = {}
    for pkg in packages:
        for path in _walk(root / pkg, "*.py"):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


# --- (a) the import graph ------------------------------------------------------------------

def _resolve_relative(module: str, is_init: bool, level: int, name: str | None) -> str:
    base = module.split(".")
    if not is_init:
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _target(name: str, files: dict[str, Path]) -> str | None:
    """The project module ``import name`` runs last: the longest dotted prefix that is one."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        cand = ".".join(parts[:n])
        if cand in files:
            return cand
    return None


def _is_import_call(node: ast.Call) -> bool:
    f = node.func
    if isinstance(f, ast.Attribute):
        return f.attr == "import_module"
    return isinstance(f, ast.Name) and f.id in ("import_module", "__import__")


def module_imports(module: str, path: Path, files: dict[str, Path]) -> set[str]:
    """Project modules that ``module`` imports (statically, see the docstring's (a))."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_init = path.name == "__init__.py"
    out: set[str] = set()
    constants = {n.value for n in ast.walk(tree)
                 if isinstance(n, ast.Constant) and isinstance(n.value, str)}

    def add(name: str | None) -> None:
        target = _target(name, files) if name else None
        if target is not None and target != module:
            out.add(target)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            base = (_resolve_relative(module, is_init, node.level, node.module)
                    if node.level else node.module)
            if not base:
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                add(sub if sub in files else base)
        elif isinstance(node, ast.Call) and _is_import_call(node) and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                name = arg.value
                if name.startswith("."):
                    pkg = node.args[1] if len(node.args) > 1 else next(
                        (k.value for k in node.keywords if k.arg == "package"), None)
                    if isinstance(pkg, ast.Constant) and isinstance(pkg.value, str):
                        level = len(name) - len(name.lstrip("."))
                        head = pkg.value.split(".")
                        name = ".".join(head[: len(head) - (level - 1)] + [name.lstrip(".")])
                add(name)
            elif (isinstance(arg, ast.JoinedStr) and arg.values
                  and isinstance(arg.values[0], ast.Constant)):
                head = str(arg.values[0].value)
                out.update(m for m in files if m.startswith(head) and m != module)
            else:
                out.update(c for c in constants if c in files and c != module)
    return out


def import_graph(root: Path, packages: Iterable[str]) -> dict[str, set[str]]:
    files = package_files(root, packages)
    return {m: module_imports(m, p, files) for m, p in files.items()}


def _shortest_paths(graph: dict[str, set[str]], start: str) -> dict[str, str]:
    """Breadth-first from ``start``: each reached module -> its predecessor."""
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for u in frontier:
            for w in sorted(graph.get(u, ())):
                if w not in prev:
                    prev[w] = u
                    nxt.append(w)
        frontier = nxt
    return prev


def circles(graph: dict[str, set[str]]) -> list[tuple[list[str], list[str]]]:
    """Per group of modules that reach each other: a shortest circle through its first
    module (``[a, b, a]``) and the group's members, sorted."""
    reach = {m: _shortest_paths(graph, m) for m in graph}
    out, seen = [], set()
    for m in sorted(graph):
        if m in seen or m not in reach[m]:
            continue
        group = sorted(n for n in reach[m] if m in reach.get(n, {}))
        seen.update(group)
        path, node = [], reach[m][m]
        while node != m:
            path.append(node)
            node = reach[m][node]
        out.append(([m, *path[::-1], m], group))
    return out


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    return [cycle for cycle, _ in circles(graph)]


def test_a_no_import_circle():
    lines = []
    for cycle, group in circles(import_graph(ROOT, PACKAGES)):
        lines.append(" -> ".join(cycle))
        if len(group) > len(cycle) - 1:
            lines.append(f"    (one of the circles among {', '.join(group)})")
    assert not lines, "import circles:\n" + "\n".join(lines)


#: Which packages a package may import (the layers of docs/design.md, "Layout rules").
LAYERS = {"estimation": {"estimation"}, "sessions": {"sessions", "estimation"},
          "server": {"server", "sessions", "estimation", "web"}, "web": {"web"}}


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    return [f"{m} imports {t}" for m in sorted(graph) for t in sorted(graph[m])
            if t.split(".")[0] not in LAYERS.get(m.split(".")[0], {t.split(".")[0]})]


def test_a_layers_import_downward_only():
    found = layer_violations(import_graph(ROOT, PACKAGES))
    assert not found, ("estimation imports no other package, sessions only estimation:\n"
                       + "\n".join(found))


def test_a_layer_check_can_fail():
    graph = {"estimation.model": {"sessions.store"}, "sessions.store": {"estimation.model"},
             "server.app": {"sessions.store", "web"}, "web": set()}
    assert layer_violations(graph) == ["estimation.model imports sessions.store"]


def _write_package(root: Path, modules: dict[str, str]) -> None:
    for name, text in modules.items():
        path = root.joinpath(*name.split(".")).with_suffix(".py")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")


def test_a_cycle_finder_finds_a_circle_of_every_import_form(tmp_path):
    _write_package(tmp_path, {
        "pkg.__init__": "",
        "pkg.a": "from pkg import b\n",                          # a submodule by from-import
        "pkg.b": "def f():\n    from . import c\n",             # relative, inside a function
        "pkg.c": "import importlib\nimportlib.import_module('pkg.sub.d')\n",
        "pkg.sub.__init__": "",
        "pkg.sub.d": "from ..e import thing\n",                  # two levels up
        "pkg.e": "import pkg.a\nthing = 1\n",
        "pkg.free": "import pkg.e\n",                            # on no circle
    })
    cycles = find_cycles(import_graph(tmp_path, ["pkg"]))
    assert cycles == [["pkg.a", "pkg.b", "pkg.c", "pkg.sub.d", "pkg.e", "pkg.a"]]


def test_a_cycle_finder_follows_computed_and_fstring_imports(tmp_path):
    _write_package(tmp_path, {
        "reg.__init__": "",
        "reg.registry": """
            import importlib
            _MODULES = {"one": "reg.one"}
            def load(name):
                return importlib.import_module(_MODULES[name])
            """,
        "reg.one": "from reg.registry import load\n",
        "cmd.__init__": "",
        "cmd.main": """
            from importlib import import_module
            def run(name):
                return import_module(f"cmd.sub.{name}")
            """,
        "cmd.sub.__init__": "",
        "cmd.sub.serve": "def f():\n    import cmd.main\n",
    })
    cycles = find_cycles(import_graph(tmp_path, ["reg", "cmd"]))
    assert sorted(cycles) == [["cmd.main", "cmd.sub.serve", "cmd.main"],
                              ["reg.one", "reg.registry", "reg.one"]]


def test_a_cycle_finder_passes_a_tree_without_circles(tmp_path):
    _write_package(tmp_path, {
        "pkg.__init__": "from pkg.a import x\n",
        "pkg.a": "from pkg.b import y\nx = y\n",
        "pkg.b": "import numpy\ny = 1\n",                         # outside imports ignored
    })
    graph = import_graph(tmp_path, ["pkg"])
    assert graph == {"pkg": {"pkg.a"}, "pkg.a": {"pkg.b"}, "pkg.b": set()}
    assert find_cycles(graph) == []


# --- (b) module length ---------------------------------------------------------------------

def long_modules(files: Iterable[Path], max_lines: int = MAX_LINES) -> list[str]:
    """``path (N lines)`` for modules over ``max_lines`` without a ``Long because`` line."""
    out = []
    for path in files:
        text = path.read_text(encoding="utf-8")
        n = len(text.splitlines())
        if n <= max_lines:
            continue
        doc = ast.get_docstring(ast.parse(text)) or ""
        if not any(line.strip().startswith(LONG_MARKER) for line in doc.splitlines()):
            out.append(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path} "
                       f"({n} lines)")
    return out


def _all_python() -> list[Path]:
    return [*package_files(ROOT, PACKAGES).values(), *_walk(TESTS, "*.py")]


def test_b_no_long_module_without_a_reason():
    long = long_modules(_all_python())
    assert not long, (f"modules over {MAX_LINES} lines without a '{LONG_MARKER} ...' line "
                      "in their opening docstring:\n" + "\n".join(long))


def test_b_length_check_can_fail(tmp_path):
    body = "x = 1\n" * (MAX_LINES + 1)
    plain, reasoned, short = (tmp_path / f"{n}.py" for n in ("plain", "reasoned", "short"))
    plain.write_text('"""A module."""\n' + body)
    reasoned.write_text(f'"""A module.\n\n{LONG_MARKER} it is one table.\n"""\n' + body)
    short.write_text("x = 1\n")
    assert long_modules([plain, reasoned, short]) == [f"{plain} ({MAX_LINES + 2} lines)"]


# --- (c) no path outside the repository ----------------------------------------------------

#: What names a path outside the checkout (written so that this file does not match).
OUTSIDE = re.compile("|".join([
    r"\bshared/(?:reference|seed)", r"\.\./shared", r"/work/(?:shared)", r"\bDESIGN\.md",
    r"\bSTYLE\.md", r"""["']shared["']""", r"000_539db4\w+",   # the last: the thesis's file
]))
#: Files allowed to name the outside: the fixtures that find the reference recordings.
OUTSIDE_ALLOWED = {TESTS / "conftest.py"}
#: The dashboard's own sources are scanned too (its bundle under web/static/vendor is not).
WEB_SOURCES = ("src/*.js", "templates/*.html", "static/*.js", "static/*.css")


def outside_paths(files: Iterable[Path]) -> list[str]:
    out = []
    for path in files:
        for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            m = OUTSIDE.search(line)
            if m:
                rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
                out.append(f"{rel}:{no}: {m.group(0)!r} in {line.strip()[:80]!r}")
    return out


def test_c_no_module_names_a_path_outside_the_repository():
    files = [p for p in _all_python() if p not in OUTSIDE_ALLOWED]
    files += [p for pattern in WEB_SOURCES for p in sorted((ROOT / "web").glob(pattern))]
    found = outside_paths(files)
    assert not found, ("paths outside the repository (the project's own doc is "
                       "docs/design.md; reference recordings come from tests/conftest.py's "
                       "fixtures):\n" + "\n".join(found))


def test_c_outside_check_can_fail(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text('"""See DESIGN' + '.md."""\nROOT = HERE.parent / "sha' + 'red"\n')
    good = tmp_path / "good.py"
    good.write_text('"""See docs/design.md; shared memory is fine."""\n')
    found = outside_paths([bad, good])
    assert [f.split(": ", 1)[0] for f in found] == [f"{bad}:1", f"{bad}:2"]


# --- (e) one home per constant ------------------------------------------------------------

#: Literals with a single home module: the sample period, eq. 4.2's load
#: cell calibration, the robot-id pattern. Elsewhere they are imported by name.
HOMES = {0.0005: "estimation.model", 48.577: "estimation.loadcell",
         97.487: "estimation.loadcell", "[A-Za-z0-9_-]{1,64}": "sessions.ids"}


def stray_constants(files: dict[str, Path]) -> list[str]:
    out = []
    for module, path in sorted(files.items()):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Constant) or isinstance(node.value, bool):
                continue
            value = node.value
            if isinstance(value, str):
                value = value.removeprefix("^").removesuffix("$")
            elif not isinstance(value, float):
                continue
            home = HOMES.get(value)
            if home is not None and module != home:
                out.append(f"{module}:{node.lineno}: {node.value!r} (its home is {home})")
    return out


def test_e_one_home_per_constant():
    found = stray_constants(package_files(ROOT, PACKAGES))
    assert not found, "constants outside their home module:\n" + "\n".join(found)


def test_e_constant_check_can_fail(tmp_path):
    _write_package(tmp_path, {"p.__init__": "",
                              "p.a": "DT = 0.0005\nRE = '^[A-Za-z0-9_-]{1,64}$'\n",
                              "p.b": "HELP = 'robot id, [A-Za-z0-9_-]{1,64}'\nN = 5e-4 * 2\n"})
    assert stray_constants(package_files(tmp_path, ["p"])) == [
        "p.a:1: 0.0005 (its home is estimation.model)",
        "p.a:2: '^[A-Za-z0-9_-]{1,64}$' (its home is sessions.ids)",
        "p.b:2: 0.0005 (its home is estimation.model)",
    ]


# --- (d) TARGET LAYOUT: tests mirror the packages ------------------------------------------
# These describe the layout after the test folders move; until then they
# fail on the old folders (tests/core, tests/live, ...). Run them with -k mirror.

def mirror_problems(tests_dir: Path, root: Path, packages: Iterable[str]) -> list[str]:
    """What keeps ``tests_dir`` from mirroring ``packages`` under ``root`` (see (d))."""
    problems = []
    test_dirs = sorted({p.parent for p in _walk(tests_dir, "test_*.py")})
    for folder in test_dirs:
        rel = folder.relative_to(tests_dir)
        if not rel.parts or rel.parts[0] in SPECIAL_TEST_DIRS:
            continue
        if rel.parts[0] not in packages or not (root / rel / "__init__.py").is_file():
            problems.append(f"tests/{rel.as_posix()} mirrors no package "
                            f"(expected a folder {rel.as_posix()}/ with an __init__.py)")
    for folder in test_dirs:
        rel = folder.relative_to(tests_dir)
        for path in sorted(folder.glob("test_*.py")):
            head = path.stem.split("_")[1] if path.stem.count("_") >= 2 else ""
            if len(head) >= 3 and any(part.startswith(head) for part in rel.parts):
                problems.append(f"tests/{path.relative_to(tests_dir).as_posix()}: the prefix "
                                f"'test_{head}_' repeats its folder")
    # pytest (rootdir, prepend mode) names a module by the packages above it: a folder with
    # an __init__.py under one without would be imported as a bare 'estimation', shadowing
    # the real package; two test modules of the same name need packages around them.
    for init in _walk(tests_dir, "__init__.py"):
        for parent in init.parent.relative_to(tests_dir).parents:
            if not (tests_dir / parent / "__init__.py").is_file():
                above = "tests/" + ("" if parent == Path() else parent.as_posix())
                problems.append(f"tests/{init.parent.relative_to(tests_dir).as_posix()} has "
                                f"an __init__.py but {above} has none")
                break
    by_name: dict[str, list[Path]] = {}
    for path in _walk(tests_dir, "test_*.py"):
        by_name.setdefault(path.name, []).append(path)
    for name, paths in sorted(by_name.items()):
        if len(paths) > 1:
            for path in paths:
                if not (path.parent / "__init__.py").is_file():
                    problems.append(f"tests/{path.relative_to(tests_dir).as_posix()}: "
                                    f"{name} appears {len(paths)} times and its folder "
                                    "has no __init__.py")
    return problems


def test_d_tests_mirror_the_packages():
    problems = mirror_problems(TESTS, ROOT, PACKAGES)
    assert not problems, "tests/ does not mirror the packages:\n" + "\n".join(problems)


def test_d_mirror_check_can_fail(tmp_path):
    _write_package(tmp_path, {"est.__init__": "", "est.sim.__init__": ""})
    for name in ("tests/__init__", "tests/est/__init__", "tests/est/test_model",
                 "tests/est/sim/__init__", "tests/est/sim/test_plant",
                 "tests/browser/test_pages", "tests/test_layout"):
        _write_package(tmp_path, {name.replace("/", "."): ""})
    assert mirror_problems(tmp_path / "tests", tmp_path, ["est"]) == []
    _write_package(tmp_path, {"tests.core.test_model": "", "tests.est.test_est_cli": "",
                              "tests.est.sim.deep.__init__": "",
                              "tests.est.sim.deep.test_x": ""})
    (tmp_path / "tests/est/sim/__init__.py").unlink()
    problems = mirror_problems(tmp_path / "tests", tmp_path, ["est"])
    assert problems == [
        "tests/core mirrors no package (expected a folder core/ with an __init__.py)",
        "tests/est/sim/deep mirrors no package (expected a folder est/sim/deep/ with an "
        "__init__.py)",
        "tests/est/test_est_cli.py: the prefix 'test_est_' repeats its folder",
        "tests/est/sim/deep has an __init__.py but tests/est/sim has none",
        "tests/core/test_model.py: test_model.py appears 2 times and its folder has no "
        "__init__.py",
    ]


def test_d_packages_ship_no_test_fixtures():
    """Fixtures live in tests/ helpers: no package module imports pytest or tests."""
    files = package_files(ROOT, PACKAGES)
    found = []
    for module, path in files.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            else:
                continue
            found += [f"{module} imports {n}" for n in names
                      if n.split(".")[0] in ("pytest", "tests", "hypothesis")]
    assert not found, "\n".join(found)


@pytest.mark.parametrize("package", PACKAGES)
def test_packages_are_found(package):
    """The checks above see every package (a renamed one would pass them vacuously)."""
    assert any(m == package or m.startswith(package + ".")
               for m in package_files(ROOT, [package]))


# --- (f) few modules side by side -------------------------------------------------------------

def crowded_folders(root: Path, limits: dict[str, int]) -> list[str]:
    """Folders of ``limits`` holding more modules than their limit, with their modules."""
    out = []
    for folder, most in sorted(limits.items()):
        names = sorted(p.name for p in (root / folder).glob("*.py"))
        if len(names) > most:
            out.append(f"{folder}/: {len(names)} modules (at most {most}): {', '.join(names)}")
    return out


def test_f_few_modules_at_the_top_of_server_and_live():
    for folder in MAX_TOP_MODULES:
        assert (ROOT / folder / "__init__.py").is_file(), folder
    crowded = crowded_folders(ROOT, MAX_TOP_MODULES)
    assert not crowded, "\n".join(crowded)


def test_f_crowding_check_can_fail(tmp_path):
    _write_package(tmp_path, {"srv.__init__": "", "srv.a": "", "srv.b": ""})
    assert crowded_folders(tmp_path, {"srv": 3}) == []
    _write_package(tmp_path, {"srv.c": ""})
    assert crowded_folders(tmp_path, {"srv": 3}) == [
        "srv/: 4 modules (at most 3): __init__.py, a.py, b.py, c.py"]


# --- (g) no tracker citations ----------------------------------------------------------------

#: One of the words issue, item or finding (either case, singular or plural), then a number,
#: with or without "#": a number in a tracker nobody has.
CITATION = re.compile(r"\b(?:issue|item|finding)s?\s*#?\d+", re.IGNORECASE)


def citations(root: Path, paths: Iterable[str]) -> list[str]:
    """``path:line: text`` for every tracker citation in the text files ``paths``."""
    out = []
    for rel in paths:
        path = root / rel
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue                               # binary files (images, fonts) and gone ones
        for n, line in enumerate(text.splitlines(), 1):
            if CITATION.search(line):
                out.append(f"{rel}:{n}: {line.strip()[:80]}")
    return out


def _tracked_files() -> list[str]:
    try:
        listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                                check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        listed = []
    if not listed:                                 # an exported tree: every file but the skipped
        listed = [p.relative_to(ROOT).as_posix() for p in _walk(ROOT, "*") if p.is_file()]
    return [p for p in listed if "vendor/" not in p and "node_modules/" not in p]


def test_g_no_tracker_citation_in_any_tracked_file():
    files = _tracked_files()
    assert len(files) > 100 and "tests/test_layout.py" in files   # the scan sees the tree
    found = citations(ROOT, files)
    assert not found, "tracker citations (say why in words instead):\n" + "\n".join(found)


def test_g_citation_check_can_fail(tmp_path):
    # the cited lines are built from the words, so that this file cites nothing itself
    issue, finding, item = "issue", "finding", "item"
    lines = {"a.py": f"x = 1  # see {issue} 14",
             "b.md": f"{finding.title()}s 5 and 6\n{issue.title()} #3\n{item} 2",
             "c.md": "talus pki issue robot-1 (issues a certificate, findings of a check)"}
    for name, text in lines.items():
        (tmp_path / name).write_text(text + "\n", encoding="utf-8")
    (tmp_path / "d.bin").write_bytes(b"\xff\xfe\x00")
    b = lines["b.md"].splitlines()
    assert citations(tmp_path, ["a.py", "b.md", "c.md", "d.bin"]) == [
        f"a.py:1: {lines['a.py']}", f"b.md:1: {b[0]}", f"b.md:2: {b[1]}", f"b.md:3: {b[2]}"]
