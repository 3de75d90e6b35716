"""The notebooks as nbgrader source notebooks: ``python -m meshae.course.assignments`` (``make assignments``).

The solution notebooks in ``notebooks/`` are nbgrader *source* notebooks: an instructor copies them into
``source/<assignment>/`` of an nbgrader course and runs ``nbgrader generate_assignment`` and
``nbgrader autograde`` as for any nbgrader course. This module writes that course folder
(:func:`course_folder`) and runs nbgrader in it; nbgrader itself blanks the solution regions, clears the outputs,
locks and checksums the graded cells, executes submissions and scores each graded cell.

**The metadata scheme** (cell metadata ``nbgrader``, ``schema_version`` 3):

- the *exercise cell* holds one top-level function whose body, the part the student writes, sits between
  ``### BEGIN SOLUTION`` and ``### END SOLUTION``; its metadata is ``solution: true, grade: false, locked: false``
  and ``grade_id`` is the exercise's name, the key of its checks in :data:`meshae.course.checks.EXERCISES`;
- right after it, the *graded test cell* (:func:`test_cell`): ``grade: true, solution: false, locked: true``,
  ``points`` :data:`POINTS`, ``grade_id`` ``NAME_checks``; it calls :func:`meshae.course.checks.grade`, which prints
  the feedback and raises unless every check passes, so nbgrader gives its points only for a full pass;
- every other cell has no ``nbgrader`` metadata: nbgrader copies it as it is.

**Adding an exercise:** put the function in a cell of its own, the markers around the part the student writes;
add ``NAME`` with its checks to :data:`meshae.course.checks.EXERCISES` (and a wrong implementation to
``tests/test_checks.py``); run ``python -m meshae.course.assignments --mark CELL_ID=NAME notebooks/NN_x.ipynb``
(writes the metadata and the graded test cell) and ``make assignments``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ASSIGNMENT = "meshae"
POINTS = 1
SCHEMA_VERSION = 3
#: An nbgrader course's configuration. The Execute timeout is per cell: nbgrader's default is shorter than the
#: training cells of the full-size notebooks.
NBGRADER_CONFIG = """c = get_config()  # noqa: F821  (nbgrader's config loader defines it)
c.CourseDirectory.root = {root!r}
c.CourseDirectory.course_id = "meshae"
c.Execute.timeout = {timeout}
"""
DEFAULT_TIMEOUT = 1800


class NotebookError(ValueError):
    """A notebook that cannot be read, or nbgrader refused (its message says why)."""


# --- the metadata scheme ---------------------------------------------------------------------------------------

def _meta(grade_id: str, *, solution: bool, grade: bool, locked: bool, points: int | None = None) -> dict:
    meta = {"grade": grade, "grade_id": grade_id, "locked": locked, "schema_version": SCHEMA_VERSION,
            "solution": solution, "task": False}
    if points is not None:
        meta["points"] = points
    return meta


def test_cell(name: str, function: str) -> dict:
    """The graded test cell of exercise ``name`` (function ``function``): a locked nbgrader grade cell."""
    source = ["# Graded by nbgrader: full points only when every check passes; a failure names the check, with\n",
              "# the expected and obtained values.\n",
              "from meshae.course import checks\n",
              "\n",
              f"checks.grade({name!r}, globals().get({function!r}))"]
    return {"cell_type": "code", "execution_count": None, "id": f"checks-{name}"[:64],
            "metadata": {"nbgrader": _meta(f"{name}_checks", solution=False, grade=True, locked=True,
                                           points=POINTS)},
            "outputs": [], "source": source}


def mark_exercise(nb: dict, cell_id: str, name: str, function: str) -> None:
    """Make cell ``cell_id`` of ``nb`` the solution cell of exercise ``name`` and put (or replace) its graded test
    cell right after it; in place."""
    cells = nb["cells"]
    index = next((i for i, c in enumerate(cells) if c.get("id") == cell_id), None)
    if index is None:
        raise NotebookError(f"no cell with id {cell_id!r}")
    cells[index].setdefault("metadata", {})["nbgrader"] = _meta(name, solution=True, grade=False, locked=False)
    following = cells[index + 1] if index + 1 < len(cells) else {}
    replace = following.get("metadata", {}).get("nbgrader", {}).get("grade_id") == f"{name}_checks"
    cells[index + 1:index + 1 + replace] = [test_cell(name, function)]


def exercises(nb: dict) -> list[tuple[str, int]]:
    """(exercise name, cell index) of every nbgrader solution cell of ``nb``, in order."""
    return [(c["metadata"]["nbgrader"]["grade_id"], i) for i, c in enumerate(nb["cells"])
            if c.get("metadata", {}).get("nbgrader", {}).get("solution")]


def read_notebook(path) -> dict:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise NotebookError(f"{path}: not a readable notebook ({type(err).__name__}: {err})") from None


def write_notebook(nb: dict, path) -> None:
    Path(path).write_text(json.dumps(nb, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")


# --- an nbgrader course folder ---------------------------------------------------------------------------------

def course_folder(root, notebooks, assignment: str = ASSIGNMENT, timeout: int = DEFAULT_TIMEOUT) -> Path:
    """Lay out an nbgrader course at ``root``: ``nbgrader_config.py`` and ``source/<assignment>/`` with copies of
    ``notebooks``. Returns ``root``."""
    root = Path(root).resolve()
    source = root / "source" / assignment
    source.mkdir(parents=True, exist_ok=True)
    (root / "nbgrader_config.py").write_text(NBGRADER_CONFIG.format(root=str(root), timeout=int(timeout)))
    for path in map(Path, notebooks):
        shutil.copyfile(path, source / path.name)
    return root


def nbgrader(root, *args: str) -> str:
    """Run ``nbgrader ARGS`` in the course at ``root``; its log, or :class:`NotebookError` when it fails."""
    # nbgrader runs the ``alembic`` command it installs: the environment's scripts must come first on PATH, also
    # where the environment is not activated (make calls .venv/bin/python directly)
    env = dict(os.environ, PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    done = subprocess.run([sys.executable, "-m", "nbgrader", *args], cwd=root, capture_output=True, text=True,
                          env=env)
    log = done.stdout + done.stderr
    if done.returncode != 0:
        raise NotebookError(f"nbgrader {' '.join(args)} failed (exit status {done.returncode}):\n{log[-4000:]}")
    return log


def generate(notebooks, out, assignment: str = ASSIGNMENT) -> list[Path]:
    """The student versions of ``notebooks``, by ``nbgrader generate_assignment``, written to ``out``."""
    sources = [Path(p).resolve() for p in notebooks]
    out = Path(out)
    if out.resolve() in {p.parent for p in sources}:   # a student version must never replace a solution
        raise NotebookError(f"{out} holds the solution notebooks: choose another --out folder")
    with tempfile.TemporaryDirectory(prefix="meshae-nbgrader-") as tmp:
        root = course_folder(tmp, sources, assignment)
        nbgrader(root, "generate_assignment", assignment, "--force")
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for path in sources:
            shutil.copyfile(root / "release" / assignment / path.name, out / path.name)
            written.append(out / path.name)
    return written


# --- command line ---------------------------------------------------------------------------------------------

def _notebooks(paths) -> list[Path]:
    out = []
    for p in map(Path, paths):
        out += sorted(p.glob("[0-9][0-9]_*.ipynb")) if p.is_dir() else [p]
    return out


def _mark(paths, items) -> None:
    from .checks import EXERCISES  # numerics: loaded only to name the exercise's function

    for path in paths:
        nb = read_notebook(path)
        for item in items:
            cell_id, _, name = item.partition("=")
            if name not in EXERCISES:
                raise NotebookError(f"exercise {name!r} has no checks in meshae.course.checks.EXERCISES")
            mark_exercise(nb, cell_id, name, EXERCISES[name].function)
        write_notebook(nb, path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m meshae.course.assignments", description=(
        "Write the student notebooks (nbgrader generate_assignment) from the solution notebooks."))
    parser.add_argument("paths", nargs="*", default=["notebooks"], help="notebooks or folders (default notebooks/)")
    parser.add_argument("--out", default="assignments", help="output folder (default assignments/)")
    parser.add_argument("--mark", action="append", default=[], metavar="CELL_ID=NAME",
                        help="make the cell the solution cell of exercise NAME and add its graded test cell")
    args = parser.parse_args(argv)
    try:
        sources = _notebooks(args.paths)
        if args.mark:
            _mark(sources, args.mark)
            return 0
        written = generate(sources, args.out)
    except NotebookError as err:
        print(f"meshae.course.assignments: {err}", file=sys.stderr)
        return 2
    for path in written:
        names = ", ".join(name for name, _ in exercises(read_notebook(path))) or "no exercises"
        print(f"{path}: {names}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
