"""The repository's own rules: one dependency list, clean notebooks, one source of code.

These are the rules the README's "How this repository works" states; each test
here fails when a change breaks one of them.
"""

from __future__ import annotations

import ast
import importlib
import json
import re
import tomllib
from pathlib import Path

import nbformat
import pytest

from meshae.course import outputs

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
LIB = ROOT / "lib" / "meshae"


def _cells(path: Path, kind: str | None = None) -> list[dict]:
    cells = json.loads(path.read_text())["cells"]
    return [c for c in cells if kind is None or c["cell_type"] == kind]


def _source(cell: dict) -> str:
    src = cell["source"]
    return "".join(src) if isinstance(src, list) else src


def _code(path: Path) -> str:
    """A notebook's code cells as one Python module (IPython magics commented out)."""
    lines = []
    for cell in _cells(path, "code"):
        for line in _source(cell).splitlines():
            lines.append("# " + line if line.lstrip().startswith(("%", "!")) else line)
    return "\n".join(lines)


# --- 2. one dependency list ---------------------------------------------------------------

def test_pyproject_lists_the_stack_with_lower_bounds():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = {re.split(r"[<>=!~ \[]", d, maxsplit=1)[0].lower(): d for d in project["dependencies"]}
    for name in ["jax", "numpy", "scipy", "trimesh", "pyvista", "libigl", "optax", "matplotlib", "tqdm",
                 "ipywidgets"]:
        assert name in deps, f"{name} missing from pyproject dependencies"
        assert ">=" in deps[name], f"{name} needs a lower bound on the version tested"
    dev = {re.split(r"[<>=!~ \[]", d, maxsplit=1)[0].lower() for d in project["optional-dependencies"]["dev"]}
    assert {"pytest", "nbmake", "pytest-xdist", "ipykernel", "nbconvert", "ruff"} <= dev


def test_environment_yml_installs_exactly_pyproject():
    """environment.yml must not list packages of its own: its pip section installs `-e .[dev]` only."""
    text = (ROOT / "environment.yml").read_text()
    entries = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("- ")]
    items = [e[2:].strip() for e in entries]
    assert "conda-forge" in items
    pythons = [i for i in items if i.startswith("python")]
    assert pythons == ["python=3.11"], pythons
    assert "pip" in items and "pip:" in items
    others = set(items) - {"conda-forge", "python=3.11", "pip", "pip:", "-e .[dev]"}
    assert not others, f"environment.yml lists packages that pyproject.toml does not own: {sorted(others)}"
    assert "-e .[dev]" in items
    requires = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    assert requires == ">=3.11"


# --- 5. notebooks ----------------------------------------------------------------------------

def test_there_are_notebooks():
    assert NOTEBOOKS, "no notebooks found"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_committed_executed_and_fresh(path):
    """A reader sees every figure without running anything: each code cell carries the outputs of its own source."""
    nb = nbformat.read(path, as_version=4)
    assert not outputs.stale_cells(nb), f"{path.name}: {outputs.stale_cells(nb)}; run `make run NOTEBOOKS={path}`"
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3"


def test_the_freshness_check_catches_an_edited_cell():
    nb = nbformat.read(NOTEBOOKS[0], as_version=4)
    cell = next(c for c in nb.cells if c.cell_type == "code" and c.source.strip())
    cell.metadata[outputs.STAMP] = {"source": outputs.source_hash(cell)}
    cell.execution_count = 1
    cell.source += "\n# edited"
    assert any("edited" in p for p in outputs.stale_cells(nb))



def test_notebooks_run_two_at_a_time_and_one_waits_for_the_notebook_it_needs(tmp_path):
    """make run's scheduler: 08 reads what 07 writes, so given first it still starts only once 07 has finished;
    each notebook comes back executed and stamped."""
    marker = tmp_path / "written_by_07"
    sources = {"08_synthesis.ipynb": f"from pathlib import Path\nprint(Path({str(marker)!r}).read_text())",
               "07_component_analysis.ipynb": f"import time\ntime.sleep(2)\n"
                                              f"open({str(marker)!r}, 'w').write('model')"}
    paths = []
    for name, source in sources.items():
        nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(source)])
        nbformat.write(nb, tmp_path / name)
        paths.append(tmp_path / name)
    assert outputs.AFTER["08_synthesis.ipynb"] == "07_component_analysis.ipynb"
    assert outputs.run_all(paths, jobs=2, timeout=60) == 0
    for path in paths:
        assert not outputs.stale_cells(nbformat.read(path, as_version=4)), path.name
    printed = nbformat.read(paths[0], as_version=4).cells[0].outputs[0]["text"]
    assert printed.strip() == "model"

# Prose budgets of a d2l section: words of markdown per notebook and per cell, and for the whole course.
WORDS_PER_NOTEBOOK, WORDS_PER_CELL, WORDS_IN_COURSE = 2000, 300, 14000


def _words(path: Path) -> list[int]:
    return [len(re.findall(r"\S+", _source(c))) for c in _cells(path, "markdown")]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_prose_fits_its_budget(path):
    words = _words(path)
    assert sum(words) <= WORDS_PER_NOTEBOOK, f"{path.name}: {sum(words)} words of markdown"
    longest = max(range(len(words)), key=words.__getitem__)
    assert words[longest] <= WORDS_PER_CELL, f"{path.name}: markdown cell {longest} has {words[longest]} words"


def test_course_prose_fits_its_budget():
    total = sum(sum(_words(p)) for p in NOTEBOOKS)
    assert total <= WORDS_IN_COURSE, f"the course has {total} words of markdown"


def test_notebooks_are_numbered_in_order():
    numbers = []
    for path in NOTEBOOKS:
        m = re.fullmatch(r"(\d\d)_[a-z0-9_]+\.ipynb", path.name)
        assert m, f"{path.name}: notebooks are named NN_topic.ipynb"
        numbers.append(int(m.group(1)))
    assert numbers == list(range(len(numbers))), f"notebook numbers must run 00, 01, ... without gaps: {numbers}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_opens_and_closes_as_a_chapter(path):
    """The title first; then a summary that names the next notebook (exercises and *In practice* may follow)."""
    md = _cells(path, "markdown")
    number = path.name[:2]
    assert _source(md[0]).startswith(f"# {number}"), f"{path.name}: first cell is the title '# {number} · ...'"
    summaries = [_source(c) for c in md if re.match(r"#+ .*Summary", _source(c))]
    assert summaries, f"{path.name}: a markdown cell headed 'Summary'"
    later = [p for p in NOTEBOOKS if p.name > path.name]
    if later:
        assert later[0].name in summaries[-1], f"{path.name}: the summary names the next notebook {later[0].name}"
    assert _cells(path)[-1]["cell_type"] == "markdown", f"{path.name}: ends with a markdown cell"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_has_self_checks(path):
    tree = ast.parse(_code(path))
    asserts = [n for n in ast.walk(tree) if isinstance(n, ast.Assert)]
    assert len(asserts) >= 3, f"{path.name}: self-check cells need asserts that fail on a wrong implementation"
    assert any("Self-check" in _source(c) for c in _cells(path, "markdown")), \
        f"{path.name}: mark self-check cells with a 'Self-check' heading"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_takes_sizes_from_meshae_config(path):
    code = _code(path)
    assert "MESHAE_FAST" not in code, f"{path.name} reads MESHAE_FAST: sizes come from meshae.config"
    assert "os.environ" not in code, f"{path.name} reads the environment: sizes come from meshae.config"


# --- 6. one source of truth for code ------------------------------------------------------------

def _library_names() -> set[str]:
    """Public functions and classes reachable as ``meshae.<module>.<name>`` (private modules' names count
    only where a public module re-exports them)."""
    names = set()
    for path in LIB.glob("*.py"):
        if path.stem.startswith("_"):
            continue
        module = importlib.import_module(f"meshae.{path.stem}")
        names |= {name for name, value in vars(module).items()
                  if not name.startswith("_") and callable(value)
                  and getattr(value, "__module__", "").startswith("meshae")}
    return names


def _unchecked_shadows(code: str, library_names: set[str]) -> set[str]:
    """Functions a notebook defines under a library name without comparing them to the library."""
    tree = ast.parse(code)
    defined = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    checked = set()
    for node in ast.walk(tree):
        func = getattr(node, "func", None)
        name = getattr(func, "id", getattr(func, "attr", ""))
        if isinstance(node, ast.Call) and name == "assert_matches_library" and node.args:
            first = node.args[0]
            if isinstance(first, ast.Call) and getattr(first.func, "id", "") == "float64" and first.args:
                first = first.args[0]                      # assert_matches_library(float64(twin), ...)
            if isinstance(first, ast.Name):
                checked.add(first.id)
    return (defined & library_names) - checked


def test_the_single_source_check_catches_an_unchecked_twin():
    names = {"polar", "features"}
    assert _unchecked_shadows("def polar(T):\n    return T", names) == {"polar"}
    assert _unchecked_shadows("def polar(T):\n    return T\nassert_matches_library(polar, m.polar, 1)", names) == set()
    wrapped = "def polar(T):\n    return T\nassert_matches_library(float64(polar), m.polar)"
    assert _unchecked_shadows(wrapped, names) == set()
    assert _unchecked_shadows("def helper(T):\n    return T", names) == set()


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_functions_named_like_the_library_are_checked_against_it(path):
    """Mechanism (b) of the README: the library is the source; a notebook's didactic twin must be compared."""
    unchecked = _unchecked_shadows(_code(path), _library_names())
    assert not unchecked, (f"{path.name} defines {sorted(unchecked)}, named like library functions, without "
                           "assert_matches_library(...) against them")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebooks_do_not_import_each_other(path):
    code = "\n".join(_source(c) for c in _cells(path, "code"))
    assert not re.search(r"^\s*%run\b", code, re.M), f"{path.name}: %run another notebook; import meshae instead"
    assert "import_ipynb" not in code and not re.search(r"^\s*(from|import)\s+notebooks\b", code, re.M), \
        f"{path.name} imports another notebook; shared code belongs in lib/meshae"


# --- dependencies run one way ----------------------------------------------------------------------

PLOTTING = {"matplotlib", "pyvista", "vtk"}
TOP_LAYER = {"viz", "cli", "__main__"}   # modules allowed to plot


def _imports(path: Path) -> set[str]:
    """Every module a file imports; relative ones keep their dots ('.viz', '.errors')."""
    mods = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            mods |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = "." * node.level + (node.module or "")
            mods.add(base)
            mods |= {base + ("." if node.module else "") + a.name for a in node.names}
    return mods


def _local(mod: str) -> str:
    """'.viz.render' -> 'viz' for a relative import inside meshae, '' otherwise."""
    return mod.lstrip(".").split(".")[0] if mod.startswith(".") else ""


@pytest.mark.parametrize("path", sorted(LIB.rglob("*.py")), ids=lambda p: p.name)
def test_library_never_imports_data_gen_or_notebooks(path):
    mods = _imports(path)
    assert not any(m == "data_gen" or m.startswith("data_gen.") for m in mods), f"{path.name} imports data_gen"
    assert not any("notebooks" in m for m in mods), f"{path.name} imports a notebook"


@pytest.mark.parametrize("path", sorted(LIB.rglob("*.py")), ids=lambda p: p.name)
def test_numerics_never_import_plotting(path):
    if path.stem in TOP_LAYER:
        return
    mods = _imports(path)
    bad = {m for m in mods if m.split(".")[0] in PLOTTING or _local(m) in TOP_LAYER}
    assert not bad, f"{path.name} is numerics but imports {sorted(bad)}"


def test_acap_stands_alone():
    """The representation depends on no other part of the method (the network builds on it, not vice versa)."""
    package = sorted((LIB / "acap").glob("*.py"))
    allowed = {"", "errors", "mesh"} | {p.stem for p in package}
    for path in package:
        for mod in _imports(path):
            assert _local(mod) in allowed, f"acap/{path.name} imports {mod}"


METHOD = sorted(p for p in LIB.rglob("*.py") if "course" not in p.relative_to(LIB).parts)


@pytest.mark.parametrize("path", METHOD, ids=lambda p: str(p.relative_to(LIB)))
def test_the_method_never_imports_the_course_tooling(path):
    """meshae.course (checks, nbgrader, self-checks) sits beside the method: the method's modules never need it."""
    bad = {m for m in _imports(path) if _local(m) == "course" or m.startswith("meshae.course")}
    assert not bad, f"{path.name} imports the course tooling: {sorted(bad)}"


# Infrastructure of the course and the command line, not a piece of the method: no notebook teaches it.
NOT_TAUGHT = {"__init__", "__main__", "errors", "config", "cli", "validate"}
TAUGHT = re.compile(r"Taught in notebooks? (\d\d(?:, \d\d)*) \(")


def _taught_in(path: Path) -> list[str]:
    found = TAUGHT.search(ast.get_docstring(ast.parse(path.read_text())) or "")
    return found.group(1).split(", ") if found else []


def _module(path: Path) -> str:
    """lib/meshae/acap/feature.py -> 'meshae.acap.feature'."""
    return ".".join(path.relative_to(LIB.parent).with_suffix("").parts)


@pytest.mark.parametrize("path", [p for p in METHOD if p.stem not in NOT_TAUGHT], ids=lambda p: str(p.relative_to(LIB)))
def test_every_library_module_names_the_notebook_that_teaches_it(path):
    """d2l's rule: each exported piece traces to its notebook. The docstring names it, the notebook exists, and it
    uses the module (a private module counts as used where the public module that imports it is taught; a module
    of a package, where the package's names from it are used)."""
    numbers = _taught_in(path)
    assert numbers, f"{path.name}: its docstring has no 'Taught in notebook NN (...)' line"
    by_number = {p.name[:2]: p for p in NOTEBOOKS}
    users = [q.stem for q in LIB.glob("*.py") if path.stem in {_local(m) for m in _imports(q)}]
    parent = importlib.import_module(_module(path).rsplit(".", 1)[0])   # meshae, or the package holding it
    exported = [name for name in getattr(parent, "__all__", [])
                if getattr(getattr(parent, name), "__module__", "") == _module(path)]
    prefix = "" if parent.__name__ == "meshae" else rf"{parent.__name__.split('.')[-1]}\."
    handles = "(" + "|".join([rf"{path.stem}\.\w", rf"import .*\b{path.stem}"] + [prefix + e for e in exported]) + ")"
    for n in numbers:
        assert n in by_number, f"{path.name}: notebook {n} does not exist"
        if path.stem.startswith("_"):
            assert any(n in _taught_in(LIB / f"{u}.py") for u in users if not u.startswith("_")), \
                f"{path.name}: no public module that imports it is taught in notebook {n}"
        else:
            assert re.search(rf"\b{handles}\b", _code(by_number[n])), \
                f"{path.name}: notebook {n} never uses {_module(path)}"
        assert by_number[n].name in path.read_text(), f"{path.name}: name notebook {n}'s file, for the reader"


# --- 3. the two commands ---------------------------------------------------------------------------

def test_make_test_runs_ruff_units_and_notebooks_in_fast_mode():
    make = (ROOT / "Makefile").read_text()
    assert "ruff check" in make
    test_recipe = make.split("\ntest:", 1)[1].split("\n\n", 1)[0]
    assert "MESHAE_FAST=1" in test_recipe and "--nbmake" in test_recipe and "tests" in test_recipe
    assert "ipykernel install --sys-prefix" in make
    assert (ROOT / ".ci" / "run").read_text().strip().endswith("make test")


def test_readme_quick_start_and_course_map():
    readme = (ROOT / "README.md").read_text()
    assert "make run" in readme and "make test" in readme and "conda env create -f environment.yml" in readme
    for path in NOTEBOOKS:
        assert path.name in readme, f"README course map lacks {path.name}"
    assert "How this repository works" in readme and "Cite" in readme
