"""Student notebooks generated from the solution notebooks: ``python -m meshae.assignments`` (``make assignments``).

The conventions (the README's "For instructors" says the same):

**Markers.** In a solution notebook an exercise is the body of one top-level function, between nbgrader's
markers::

    def polar(T):
        # T = R S, R a proper rotation, S symmetric; batched over leading axes.
        ### BEGIN SOLUTION
        U, sigma, Vt = np.linalg.svd(T)
        ...
        return R, S
        ### END SOLUTION

The generator replaces everything from ``### BEGIN SOLUTION`` to ``### END SOLUTION`` (both included) by
``# YOUR CODE HERE`` and ``raise NotImplementedError``, at the marker's indentation. The ``def`` line and what
precedes the markers (the docstring or comment stating the task) stay.

**Tags** (cell metadata ``tags``; in JupyterLab: the property inspector, "Cell tags").

- ``exercise:NAME`` on the cell holding the function. The cell holds *definitions only* (imports, ``def``,
  ``class``, constants computed from imported modules): the grader runs it whole, without the notebook's data.
  ``NAME`` is the key of the exercise's checks in :data:`meshae.checks.EXERCISES`, which also names the function.
- ``requires:NAME`` on every later cell that needs the finished exercise (one tag per exercise it needs). In the
  student notebook such a cell starts with the cell magic ``%%requires NAME``: while the exercise is open (its
  function still raises NotImplementedError) the cell prints ``exercise NAME is open: cell skipped`` instead of
  failing, so the notebook executes top to bottom; once it is solved the cell runs as written.
  ``python -m meshae.assignments --check`` lists the cells that need a ``requires:`` tag (found by following the
  names each cell reads back to the exercise function), and ``--fix-tags`` writes them into the notebooks.

**Adding an exercise** to a notebook: put the function in a cell of its own (definitions only) followed by the
cells that use it; add the markers around the part the student writes; tag the cell ``exercise:NAME``; add
``NAME`` with its checks to :data:`meshae.checks.EXERCISES` (and a wrong implementation to
``tests/test_checks.py``); run ``python -m meshae.assignments --fix-tags notebooks/NN_x.ipynb`` and
``make assignments``; ``tests/test_assignments.py`` then checks that the solution scores 100% and the student
version 0 and executes.

This module is in the top layer (it may import IPython, lazily, for the cell magic); it never imports plotting,
``data_gen`` or the notebooks.
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import re
import symtable
import sys
from dataclasses import dataclass, field
from pathlib import Path

BEGIN = "### BEGIN SOLUTION"
END = "### END SOLUTION"
STUB = ("# YOUR CODE HERE", "raise NotImplementedError")
EXERCISE_TAG = "exercise:"
REQUIRES_TAG = "requires:"
SETUP_TAG = "assignment:setup"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class NotebookError(ValueError):
    """A notebook that cannot be read, or whose markers and tags break the conventions above."""


# --- reading notebooks --------------------------------------------------------------------------------------

def read_notebook(path) -> dict:
    """The notebook's JSON; :class:`NotebookError` for a missing file or one that is not a notebook."""
    path = Path(path)
    try:
        nb = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise NotebookError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise NotebookError(f"{path}: not a readable notebook ({type(err).__name__}: {err})") from None
    if not isinstance(nb, dict) or not isinstance(nb.get("cells"), list):
        raise NotebookError(f"{path}: not a notebook (no list of cells)")
    return nb


def cell_source(cell: dict) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else str(src)


def set_cell_source(cell: dict, text: str) -> None:
    cell["source"] = text.splitlines(keepends=True)


def cell_tags(cell: dict) -> list[str]:
    found = cell.get("metadata", {}).get("tags", [])
    return [t for t in found if isinstance(t, str)] if isinstance(found, list) else []


def exercise_of(cell: dict) -> str | None:
    names = [t[len(EXERCISE_TAG):] for t in cell_tags(cell) if t.startswith(EXERCISE_TAG)]
    if len(names) > 1:
        raise NotebookError(f"a cell has several exercise tags: {names}; one exercise per cell")
    return names[0] if names else None


def requirements_of(cell: dict) -> list[str]:
    return [t[len(REQUIRES_TAG):] for t in cell_tags(cell) if t.startswith(REQUIRES_TAG)]


def python_source(text: str) -> str:
    """Cell source with IPython magics and shell escapes commented out, so that ``ast`` can parse it."""
    return "\n".join("# " + ln if ln.lstrip().startswith(("%", "!")) else ln for ln in text.splitlines())


@dataclass
class ExerciseCell:
    """An exercise as found in a notebook: its tag name, cell index, function name, marker line numbers."""

    name: str
    cell: int
    function: str
    regions: list = field(default_factory=list)      # [(begin line, end line)], 0-based, inclusive


def _regions(text: str, where: str) -> list[tuple[int, int]]:
    regions, start = [], None
    for k, line in enumerate(text.splitlines()):
        stripped = line.strip()
        if stripped.startswith(BEGIN):
            if start is not None:
                raise NotebookError(f"{where}: '{BEGIN}' at line {k + 1} inside another solution region")
            start = k
        elif stripped.startswith(END):
            if start is None:
                raise NotebookError(f"{where}: '{END}' at line {k + 1} without '{BEGIN}'")
            regions.append((start, k))
            start = None
    if start is not None:
        raise NotebookError(f"{where}: '{BEGIN}' at line {start + 1} is never closed by '{END}'")
    return regions


def exercises(nb: dict, where: str = "notebook") -> list[ExerciseCell]:
    """The notebook's exercises, in order; :class:`NotebookError` where markers and tags disagree."""
    found, seen = [], set()
    for i, cell in enumerate(nb["cells"]):
        text = cell_source(cell)
        name = exercise_of(cell) if cell.get("cell_type") == "code" else None
        regions = _regions(text, f"{where} cell {i}")
        if name is None:
            if regions:
                raise NotebookError(f"{where} cell {i} has solution markers but no '{EXERCISE_TAG}NAME' tag")
            continue
        if not _NAME.match(name):
            raise NotebookError(f"{where} cell {i}: exercise name {name!r} must be a Python identifier")
        if name in seen:
            raise NotebookError(f"{where}: exercise {name!r} is tagged on two cells")
        seen.add(name)
        function = None
        try:
            tree = ast.parse(python_source(text))
        except SyntaxError:
            tree = None
        if tree is not None:
            for node in tree.body:
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and regions and \
                        node.lineno - 1 <= regions[0][0] <= node.end_lineno - 1:
                    function = node.name
            if regions and function is None:
                raise NotebookError(f"{where} cell {i} (exercise {name}): the solution markers must sit inside "
                                    "a top-level function")
        if function is None:
            function = _registered_function(name)
        found.append(ExerciseCell(name, i, function, regions))
    return found


def _registered_function(name: str) -> str:
    from .checks import EXERCISES  # numerics: loaded only when an exercise cell has no markers

    return EXERCISES[name].function if name in EXERCISES else name


# --- which cells need a finished exercise ---------------------------------------------------------------------

def _symbols(code: str) -> tuple[set[str], set[str]]:
    """(names a piece of code reads from the enclosing namespace, names it binds there), by ``symtable``."""
    top = symtable.symtable(code, "<cell>", "exec")
    reads, binds = set(), set()
    for sym in top.get_symbols():
        if sym.is_referenced():
            reads.add(sym.get_name())
        if sym.is_assigned() or sym.is_imported() or sym.is_namespace():
            binds.add(sym.get_name())

    def free(table):
        for child in table.get_children():
            for sym in child.get_symbols():
                if sym.is_referenced() and (sym.is_global() or sym.is_free()) and not sym.is_declared_global():
                    reads.add(sym.get_name())
            free(child)

    free(top)
    return reads, binds


def _names(text: str) -> tuple[set[str], set[str], set[str]]:
    """(names a cell reads from the notebook's namespace, names it binds, names it mutates in place).

    Statement by statement: a name the cell bound in an earlier statement is its own, not a read; in a compound
    statement (``for``, ``with``, ``if``...) the names it binds itself are its own too.
    """
    try:
        tree = ast.parse(python_source(text))
    except SyntaxError:
        return set(), set(), set()
    reads, binds, mutates = set(), set(), set()
    for stmt in tree.body:
        try:
            r, b = _symbols(ast.unparse(stmt))
        except SyntaxError:
            continue
        compound = not isinstance(stmt, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Expr))
        reads |= r - binds - (b if compound else set())
        binds |= b
        for node in ast.walk(stmt):
            targets = []
            if isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                while isinstance(t, (ast.Subscript, ast.Attribute)):
                    t = t.value
                    if isinstance(t, ast.Name):
                        mutates.add(t.id)
    return reads, binds, mutates


def infer_requires(nb: dict) -> dict[int, set[str]]:
    """For each code cell that needs a finished exercise: {cell index: exercise names}.

    Follows names: the exercise function is 'tainted' by its exercise; a later cell that reads a tainted name
    needs those exercises, and the names it binds (or mutates) become tainted in turn; a clean cell that rebinds
    a name clears it. Exercise cells themselves never need a tag (they only define).
    """
    found = {e.cell: e for e in exercises(nb)}
    taint: dict[str, set[str]] = {}
    needs: dict[int, set[str]] = {}
    for i, cell in enumerate(nb["cells"]):
        if cell.get("cell_type") != "code":
            continue
        if i in found:
            taint[found[i].function] = {found[i].name}
            continue
        reads, binds, mutates = _names(cell_source(cell))
        deps = set().union(*(taint.get(n, set()) for n in reads)) if reads else set()
        if deps:
            needs[i] = deps
            for n in binds | mutates:
                taint[n] = taint.get(n, set()) | deps
        else:
            for n in binds:
                taint.pop(n, None)
    return needs


def missing_tags(nb: dict) -> dict[int, set[str]]:
    """Cells whose ``requires:`` tags lack an exercise :func:`infer_requires` finds they need."""
    out = {}
    for i, deps in infer_requires(nb).items():
        lacking = deps - set(requirements_of(nb["cells"][i]))
        if lacking:
            out[i] = lacking
    return out


def fix_tags(nb: dict) -> int:
    """Add the missing ``requires:`` tags in place; returns how many tags were added."""
    added = 0
    for i, lacking in missing_tags(nb).items():
        meta = nb["cells"][i].setdefault("metadata", {})
        meta["tags"] = list(meta.get("tags", [])) + [REQUIRES_TAG + n for n in sorted(lacking)]
        added += len(lacking)
    return added


# --- generating the student notebook --------------------------------------------------------------------------

def blank_solutions(text: str, regions=None) -> str:
    """The cell source with every solution region replaced by the stub."""
    lines = text.splitlines()
    regions = _regions(text, "cell") if regions is None else regions
    out, k = [], 0
    for begin, end in regions:
        out += lines[k:begin]
        indent = lines[begin][: len(lines[begin]) - len(lines[begin].lstrip())]
        out += [indent + s for s in STUB]
        k = end + 1
    out += lines[k:]
    return "\n".join(out) + ("\n" if text.endswith("\n") else "")


def solution_lines(nb: dict) -> list[str]:
    """The stripped, non-empty lines inside the notebook's solution regions (what must not reach students)."""
    out = []
    for ex in exercises(nb):
        lines = cell_source(nb["cells"][ex.cell]).splitlines()
        for begin, end in ex.regions:
            out += [ln.strip() for ln in lines[begin + 1:end] if ln.strip()]
    return out


def _clean(cell: dict) -> None:
    if cell.get("cell_type") == "code":
        cell["outputs"] = []
        cell["execution_count"] = None
    cell.get("metadata", {}).pop("execution", None)


def student_notebook(nb: dict, where: str = "notebook") -> dict:
    """The student version of a solution notebook (a new dict; ``nb`` is not changed)."""
    found = exercises(nb, where)
    out = copy.deepcopy(nb)
    for cell in out["cells"]:
        _clean(cell)
    if not found:
        return out
    by_cell = {e.cell: e for e in found}
    names = {e.name for e in found}
    for i, cell in enumerate(out["cells"]):
        if i in by_cell:
            set_cell_source(cell, blank_solutions(cell_source(cell), by_cell[i].regions))
        elif cell.get("cell_type") == "code":
            needed = [n for n in requirements_of(cell) if n in names]
            if needed:
                set_cell_source(cell, f"%%requires {' '.join(needed)}\n" + cell_source(cell))
    first_code = next(i for i, c in enumerate(out["cells"]) if c.get("cell_type") == "code")
    declared = " ".join(f"{e.name}={e.function}" for e in found)
    setup = {"cell_type": "code", "execution_count": None, "id": f"assign-{first_code:04d}",
             "metadata": {"tags": [SETUP_TAG]}, "outputs": [],
             "source": ["# Generated for the assignment: cells marked %%requires skip themselves while their\n",
                        "# exercise is open. Exercises here: " + ", ".join(e.name for e in found) + ".\n",
                        "%load_ext meshae.assignments\n", f"%exercises {declared}"]}
    out["cells"].insert(first_code, setup)
    out.setdefault("metadata", {})["meshae_assignment"] = {
        "exercises": [{"name": e.name, "function": e.function} for e in found]}
    return out


def write_notebook(nb: dict, path: Path) -> None:
    from .io import write_atomic
    write_atomic(path, (json.dumps(nb, indent=1, ensure_ascii=False) + "\n").encode("utf-8"))


def generate_assignments(sources, out_dir) -> list[dict]:
    """Write the student version of every notebook in ``sources`` to ``out_dir``; a manifest of what was written.

    Notebooks without exercises are copied with their outputs cleared, so ``out_dir`` holds the whole course.
    Also writes ``out_dir/exercises.json`` (notebook -> exercises and points) for a learning-management system.
    """
    out_dir = Path(out_dir)
    sources = [Path(p) for p in sources]
    for path in sources:   # checked before anything is written: a student version must never replace a solution
        target = out_dir / path.name
        if target.exists() and target.resolve() in {q.resolve() for q in sources}:
            raise NotebookError(f"{target}: is a solution notebook given as input; writing its student version "
                                "there would blank its solutions: choose another --out folder")
    manifest = []
    for path in sources:
        nb = read_notebook(path)
        missing = missing_tags(nb)
        if missing:
            detail = "; ".join(f"cell {i} needs {sorted(d)}" for i, d in sorted(missing.items()))
            raise NotebookError(f"{path}: cells use an exercise without a requires: tag ({detail}); run "
                                f"python -m meshae.assignments --fix-tags {path}")
        student = student_notebook(nb, str(path))
        write_notebook(student, out_dir / path.name)
        found = exercises(nb, str(path))
        manifest.append({"notebook": path.name, "exercises": [e.name for e in found], "max_score": len(found)})
    from .io import write_atomic
    write_atomic(out_dir / "exercises.json", (json.dumps(_merged(out_dir, manifest), indent=1) + "\n").encode())
    return manifest


def _merged(out_dir: Path, manifest: list[dict]) -> list[dict]:
    """``manifest`` with the entries of an earlier ``exercises.json`` in ``out_dir`` for notebooks still there and
    not written again (a second batch of notebooks added to a folder keeps the first batch listed)."""
    try:
        earlier = json.loads((out_dir / "exercises.json").read_text(encoding="utf-8"))
        kept = [e for e in earlier if isinstance(e, dict) and (out_dir / str(e.get("notebook"))).is_file()]
    except (OSError, ValueError, TypeError):
        kept = []
    written = {e["notebook"] for e in manifest}
    return sorted([e for e in kept if e["notebook"] not in written] + manifest, key=lambda e: e["notebook"])


# --- the cell magic that student notebooks load ----------------------------------------------------------------

_DECLARED: dict[str, str] = {}


def _raises_not_implemented(code) -> bool:
    """Whether ``code`` still holds the stub: a reachable, bare ``raise NotImplementedError``.

    Not merely the name: a solution typed above the stub whose ``return`` leaves the stub's raise unreachable (the
    compiler drops it, the name stays in ``co_names``) is done, and so is one that raises
    ``NotImplementedError("...")`` for a case it does not handle; calling either open would skip every cell that
    needs it, forever, while the grader passes it."""
    import dis

    ops = [i for i in dis.get_instructions(code) if i.opname not in ("CACHE", "NOP", "EXTENDED_ARG")]
    if any(a.opname in ("LOAD_GLOBAL", "LOAD_NAME") and a.argval == "NotImplementedError"
           and b.opname == "RAISE_VARARGS" for a, b in zip(ops, ops[1:])):
        return True
    return any(_raises_not_implemented(c) for c in code.co_consts if hasattr(c, "co_names"))


def is_open(name: str, namespace: dict) -> bool:
    """True while exercise ``name``'s function is missing from ``namespace`` or still raises NotImplementedError
    (the stub's bare raise, reachable)."""
    fn = namespace.get(_DECLARED.get(name, name))
    code = getattr(fn, "__code__", None)
    return code is None or _raises_not_implemented(code)


def load_ipython_extension(ip) -> None:
    """``%load_ext meshae.assignments``: the line magic ``%exercises`` and the cell magic ``%%requires``."""

    def exercises_magic(line):
        for item in line.split():
            name, _, function = item.partition("=")
            _DECLARED[name] = function or name

    def requires_magic(line, cell):
        names = line.split()
        still_open = [n for n in names if is_open(n, ip.user_ns)]
        if still_open:
            print("; ".join(f"exercise {n} is open" for n in still_open)
                  + ": cell skipped (its function is missing or still raises NotImplementedError: replace '# YOUR CODE "
                  "HERE' and the raise above, run its cell, then this one)")
            return None
        result = ip.run_cell(cell, store_history=False)
        if not result.success:
            raise RuntimeError("this cell failed (traceback above)")
        return None

    ip.register_magic_function(exercises_magic, magic_kind="line", magic_name="exercises")
    ip.register_magic_function(requires_magic, magic_kind="cell", magic_name="requires")


# --- command line ---------------------------------------------------------------------------------------------

def _notebooks(paths) -> list[Path]:
    out = []
    for p in map(Path, paths):
        out += sorted(p.glob("[0-9][0-9]_*.ipynb")) if p.is_dir() else [p]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m meshae.assignments", description=(
        "Write student notebooks (solution regions blanked, outputs cleared) from the solution notebooks."))
    parser.add_argument("paths", nargs="*", default=["notebooks"], help="notebooks or folders (default notebooks/)")
    parser.add_argument("--out", default="assignments", help="output folder (default assignments/)")
    parser.add_argument("--check", action="store_true", help="only list cells lacking a requires: tag")
    parser.add_argument("--fix-tags", action="store_true", help="add the missing requires: tags in place")
    args = parser.parse_args(argv)
    try:
        sources = _notebooks(args.paths)
        if args.check or args.fix_tags:
            bad = 0
            for path in sources:
                nb = read_notebook(path)
                missing = missing_tags(nb)
                for i, deps in sorted(missing.items()):
                    needed = " ".join(REQUIRES_TAG + d for d in sorted(deps))
                    print(f"{path} cell {i} ({nb['cells'][i].get('id')}): needs {needed}")
                bad += len(missing)
                if args.fix_tags and missing:
                    fix_tags(nb)
                    write_notebook(nb, path)
            return 1 if bad and args.check else 0
        manifest = generate_assignments(sources, args.out)
    except NotebookError as err:
        print(f"meshae.assignments: {err}", file=sys.stderr)
        return 2
    for entry in manifest:
        ex = ", ".join(entry["exercises"]) or "no exercises (copied)"
        print(f"{Path(args.out) / entry['notebook']}: {ex}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
