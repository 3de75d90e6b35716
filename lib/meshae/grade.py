"""The autograder: ``python -m meshae.grade NOTEBOOK_OR_FOLDER... [--json]``.

For each submitted notebook it finds the exercises (cells tagged ``exercise:NAME``, see
:mod:`meshae.assignments`), starts a fresh Jupyter kernel (the ``meshae`` kernel that ``make install``
registers; ``python3`` where it is missing), and runs in it only what the exercises need:

1. every top-level ``import``, ``def`` and ``class`` of the notebook's code cells, in order (cheap: no data is
   loaded, nothing is trained; a definition that fails is skipped);
2. the exercise cells themselves, whole (they hold definitions only); each cell of steps 1 and 2 runs with a
   time limit (twice ``--timeout``, at least :data:`SETUP_TIMEOUT_MIN`), and one that runs past it is stopped
   and charged, by name, to its exercise alone;
3. for each exercise, the checks of :data:`meshae.checks.EXERCISES` on the student's function, through
   :func:`meshae.checks.run_exercise`, with a time limit per exercise (``--timeout``, default 60 s). An exercise that
   runs past it is interrupted (the kernel is restarted if it does not stop) and reported as timed out.

It prints, per exercise, passed or failed and, on failure, which check with the expected and obtained values
and the tolerance; ``--json`` prints a machine-readable report instead (one object for one notebook, or
``{"submissions": [...]}`` for several or a folder). The score of a course notebook counts the exercises the
registry gives its number (``01_...``), so an exercise whose tag or cell a student lost still counts (its function
is graded wherever it is defined); a notebook without exercises (00, 09, 10 of a returned assignment folder) is
"nothing to grade", not an error. Exit status: 0 when every exercise of every submission passes, 1 when one fails,
2 when a submission cannot be read (missing file, not a notebook).
Grading one notebook takes seconds: the kernel's start and ``import meshae`` dominate.

The convention a notebook follows (the same in :mod:`meshae.assignments` and the README's "For instructors"):

- an exercise is one top-level function whose body (the part the student writes) sits between nbgrader's
  ``### BEGIN SOLUTION`` and ``### END SOLUTION``; the student version has ``# YOUR CODE HERE`` and
  ``raise NotImplementedError`` there;
- its cell is tagged ``exercise:NAME`` and holds definitions only (imports, ``def``, ``class``, constants);
  ``NAME`` is the key of its checks in :data:`meshae.checks.EXERCISES`, which names the function to grade;
- every later cell that needs the finished exercise is tagged ``requires:NAME``; in the student version it
  starts with ``%%requires NAME`` and skips itself while the exercise is open
  (``python -m meshae.assignments --fix-tags NOTEBOOK`` adds these tags).

For example, notebook 06 would get an exercise ``loss`` by tagging the cell of ``loss_terms`` ``exercise:loss``,
putting the markers inside it, adding ``Exercise("loss", "06", "loss_terms", ...)`` to ``meshae.checks`` and
running ``--fix-tags`` on the notebook.

Folders are searched recursively for ``*.ipynb`` (checkpoints skipped), so an LMS export with one folder per
student grades in one command: ``python -m meshae.grade submissions/ --json > grades.json``.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from . import assignments as asg

DEFAULT_TIMEOUT = 60.0
#: The notebook's definitions get twice the exercises' time limit (the imports take most of it), at least this.
SETUP_TIMEOUT_MIN = 30.0
#: Seconds that interrupted code has to stop before its kernel is restarted (code that ignores SIGINT never stops).
INTERRUPT_GRACE = 10.0
#: ``ast.parse`` is not thread-safe in CPython 3.11 (gh-106905): notebooks graded in parallel parse one at a time,
#: and every parse of this module (``ast.parse``, ``ast.literal_eval``) holds this lock. One outside it failed a
#: CI run with "AST constructor recursion depth mismatch" (2026-12-15).
_PARSE_LOCK = threading.Lock()


# --- what the kernel runs ----------------------------------------------------------------------------------

def _transform(code: str) -> str:
    """IPython syntax (magics) to plain Python, as the kernel would run it."""
    try:
        from IPython.core.inputtransformer2 import TransformerManager
    except ImportError:   # pragma: no cover  (IPython comes with ipykernel)
        return asg.python_source(code)
    return TransformerManager().transform_cell(code)


def _definitions(text: str) -> str:
    """The top-level imports, functions and classes of a cell's source (decorators included)."""
    code = asg.python_source(text)
    try:
        tree = ast.parse(code)
    except SyntaxError:
        return ""
    lines = code.splitlines()
    keep = []
    for node in tree.body:
        if isinstance(node, (ast.Import, ast.ImportFrom, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            start = min([node.lineno] + [d.lineno for d in getattr(node, "decorator_list", [])])
            keep.append("\n".join(lines[start - 1:node.end_lineno]))
    return "\n\n".join(keep)


def grading_blocks(nb: dict) -> list[tuple[str, str, str | None]]:
    """(label, Python code, exercise name or None) for every cell the kernel runs before the checks."""
    by_cell = {e.cell: e.name for e in asg.exercises(nb)}
    blocks = []
    for i, cell in enumerate(nb["cells"]):
        if cell.get("cell_type") != "code":
            continue
        if i in by_cell:   # labels name cells as a reader counts them, from 1
            blocks.append((f"<the exercise:{by_cell[i]} cell (cell {i + 1})>", _transform(asg.cell_source(cell)),
                           by_cell[i]))
        else:
            code = _definitions(asg.cell_source(cell))
            if code.strip():
                blocks.append((f"<definitions of cell {i + 1}>", code, None))
    return blocks


_SETUP = """
_meshae_setup_errors = {}
def _meshae_run_block(_label, _code, _exercise):
    import linecache
    linecache.cache[_label] = (len(_code), None, _code.splitlines(True), _label)   # tracebacks quote the line
    try:
        exec(compile(_code, _label, "exec"), globals())
    except Exception as _err:
        if _exercise is not None:
            _meshae_setup_errors[_exercise] = f"{type(_err).__name__}: {_err}"[:400]
"""


def _check_code(name: str, function: str) -> str:
    return (f"_meshae_result = __import__('meshae.checks', fromlist=['run_exercise']).run_exercise({name!r}, "
            f"globals().get({function!r}), _meshae_setup_errors.get({name!r}))")


# --- the kernel ---------------------------------------------------------------------------------------------

class _Kernel:
    """A fresh kernel, with interruption and restart for code that runs past its time limit."""

    def __init__(self, kernel_name: str, cwd: Path):
        from jupyter_client.manager import start_new_kernel

        env = dict(os.environ, MPLBACKEND="Agg", PYVISTA_OFF_SCREEN="true")
        # the kernel process's own stdout/stderr carry only its log (outputs travel over the channels)
        self.km, self.kc = start_new_kernel(kernel_name=kernel_name, cwd=str(cwd), env=env, startup_timeout=120,
                                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def execute(self, code: str, timeout: float, expressions: dict | None = None) -> dict:
        """The execute reply's content; raises TimeoutError after ``timeout`` seconds (the kernel then stopped)."""
        try:
            reply = self.kc.execute_interactive(code, timeout=timeout, user_expressions=expressions or {},
                                                store_history=False, allow_stdin=False,
                                                output_hook=lambda msg: None)
        except TimeoutError:
            self._stop()
            raise
        return reply["content"]

    def _stop(self) -> None:
        """Interrupt the running code; restart the kernel if it does not come back within :data:`INTERRUPT_GRACE`."""
        self.km.interrupt_kernel()
        try:
            self.kc.execute_interactive("pass", timeout=INTERRUPT_GRACE, store_history=False,
                                        output_hook=lambda msg: None)
            self.restarted = False
        except TimeoutError:
            self.km.restart_kernel(now=True)
            self.kc.wait_for_ready(timeout=120)
            self.restarted = True

    def close(self) -> None:
        try:
            self.kc.stop_channels()
        finally:
            self.km.shutdown_kernel(now=True)


def grading_kernel(preferred: str | None = None) -> str:
    from jupyter_client.kernelspec import KernelSpecManager

    specs = KernelSpecManager().find_kernel_specs()
    for name in ([preferred] if preferred else ["meshae", "python3"]):
        if name in specs:
            return name
    raise RuntimeError(f"no Jupyter kernel {preferred or 'meshae'} (known: {sorted(specs)}); run `make install`")


# --- grading ------------------------------------------------------------------------------------------------

def _unreadable(path: Path, message: str) -> dict:
    return {"notebook": str(path), "readable": False, "skipped": False, "error": message, "score": 0,
            "max_score": len(expected_exercises(path)), "percent": 0.0, "passed": False, "exercises": [],
            "seconds": 0.0}


def _nothing_to_grade(path: Path) -> dict:
    return {"notebook": str(path), "readable": True, "skipped": True, "error": None, "score": 0, "max_score": 0,
            "percent": 0.0, "passed": True, "exercises": [], "seconds": 0.0}


def expected_exercises(path, found=()) -> list[str]:
    """The exercises of :data:`meshae.checks.EXERCISES` that the course notebook ``path`` holds: those of its
    number (``01_....ipynb``) and of the notebook any of its tagged exercises ``found`` belongs to (an LMS may
    rename the file). The score counts them whether or not the submission still tags them."""
    from .checks import EXERCISES

    numbers = {EXERCISES[e.name].notebook for e in found if e.name in EXERCISES}
    number = re.match(r"(\d\d)_", Path(path).name)
    if number is not None:
        numbers.add(number.group(1))
    return [n for n, e in EXERCISES.items() if e.notebook in numbers]


@dataclass(frozen=True)
class _Untagged:
    """An expected exercise that no cell of the submission is tagged with: its function is graded if it is there."""

    name: str


def grade_notebook(path, timeout: float = DEFAULT_TIMEOUT, kernel: str | None = None) -> dict:
    """Grade one notebook; the report :func:`main` prints (``readable`` False for a notebook it cannot read)."""
    from .checks import EXERCISES

    path = Path(path)
    start = time.perf_counter()
    try:
        with _PARSE_LOCK:
            nb = asg.read_notebook(path)
            found = asg.exercises(nb, str(path))
            blocks = grading_blocks(nb)
    except asg.NotebookError as err:
        return _unreadable(path, str(err))
    expected = expected_exercises(path, found)
    untagged = [_Untagged(n) for n in expected if n not in {e.name for e in found}]
    if not found and not untagged:   # a notebook of the course without exercises (00, 09, 10)
        return _nothing_to_grade(path)
    results = []
    known = [e for e in found if e.name in EXERCISES] + untagged
    for e in found:
        if e.name not in EXERCISES:
            results.append({"exercise": e.name, "function": e.function, "passed": False, "status": "error",
                            "message": f"no checks for exercise {e.name!r} in meshae.checks.EXERCISES",
                            "checks": []})
    if known:
        k = _Kernel(grading_kernel(kernel), path.resolve().parent)
        try:
            results += _run_in_kernel(k, blocks, known, EXERCISES, timeout)
        finally:
            k.close()
    untagged_names = {u.name for u in untagged}
    for r in results:
        if r["exercise"] in untagged_names:
            r["message"] = (f"{r['message']}; " if r["message"] else "") + (
                f"no cell is tagged {asg.EXERCISE_TAG}{r['exercise']}" + (" (was the exercise deleted?)"
                if r["status"] == "missing" else f": graded the function {r['function']} found in the notebook"))
    order = {name: n for n, name in enumerate(expected + [e.name for e in found if e.name not in expected])}
    results.sort(key=lambda r: order[r["exercise"]])
    score = sum(1 for r in results if r["passed"])
    return {"notebook": str(path), "readable": True, "skipped": False, "error": None, "score": score,
            "max_score": len(results),
            "percent": round(100.0 * score / len(results), 1), "passed": score == len(results),
            "exercises": results, "seconds": round(time.perf_counter() - start, 2)}


def setup_limit(timeout: float) -> float:
    """Seconds each cell of the notebook's definitions may take: twice the exercises' ``timeout`` (the imports take
    most of it), at least :data:`SETUP_TIMEOUT_MIN`."""
    return max(SETUP_TIMEOUT_MIN, 2 * timeout)


def _setup(k: _Kernel, blocks, timeout: float) -> str | None:
    """Run the blocks one by one; a block past the time limit is stopped and named to the exercise it belongs to
    (its other exercises still graded). None, or why nothing can be graded."""
    limit = setup_limit(timeout)
    hung = {}   # block index -> message; after a kernel restart everything else is run again
    while True:
        restarted = False
        for i, (label, code, ex) in enumerate([("<setup>", _SETUP, None)] + list(blocks)):
            if i in hung:
                if ex is not None:
                    k.execute(f"_meshae_setup_errors[{ex!r}] = {hung[i]!r}", limit)
                continue
            program = code if i == 0 else f"_meshae_run_block({label!r}, {code!r}, {ex!r})"
            try:
                content = k.execute(program, limit)
            except TimeoutError:
                hung[i] = (f"{label.strip('<>')} did not finish within {limit:g} s: a loop or a long computation at "
                           "the top level of the cell?")
                if i == 0:
                    return f"the grader's setup did not finish within {limit:g} s"
                if getattr(k, "restarted", False):
                    restarted = True
                    break
                if ex is not None:
                    k.execute(f"_meshae_setup_errors[{ex!r}] = {hung[i]!r}", limit)
                continue
            if content.get("status") != "ok":
                return f"the notebook's definitions failed: {content.get('ename')}: {content.get('evalue')}"
        if not restarted:
            return None


def _run_in_kernel(k: _Kernel, blocks, found, registry, timeout) -> list[dict]:
    results = []
    failure = _setup(k, blocks, timeout)
    for e in found:
        function = registry[e.name].function
        t0 = time.perf_counter()
        if failure is not None:
            results.append({"exercise": e.name, "function": function, "passed": False, "status": "error",
                            "message": failure, "checks": []})
            continue
        try:
            content = k.execute(_check_code(e.name, function), timeout,
                                {"r": "__import__('json').dumps(_meshae_result)"})
        except TimeoutError:
            results.append({"exercise": e.name, "function": function, "passed": False, "status": "timeout",
                            "message": f"stopped after the time limit of {timeout:g} s (an endless loop, or far "
                                       "too slow for the small test meshes)", "checks": []})
            if getattr(k, "restarted", False):
                failure = _setup(k, blocks, timeout)
            continue
        expr = content.get("user_expressions", {}).get("r", {})
        if content.get("status") != "ok" or expr.get("status") != "ok":
            why = content.get("evalue") or expr.get("evalue") or "unknown error"
            results.append({"exercise": e.name, "function": function, "passed": False, "status": "error",
                            "message": f"the checks could not run: {content.get('ename', '')} {why}".strip(),
                            "checks": []})
            continue
        with _PARSE_LOCK:   # literal_eval parses too: inside the lock, or a parse in another thread can fail
            text = ast.literal_eval(expr["data"]["text/plain"])
        report = json.loads(text)
        report["seconds"] = round(time.perf_counter() - t0, 2)
        results.append(report)
    return results


# --- output -------------------------------------------------------------------------------------------------

def format_report(report: dict) -> str:
    """The human-readable report of one notebook."""
    name = report["notebook"]
    if not report["readable"]:
        return f"{name}: CANNOT GRADE: {report['error']}"
    if report["skipped"]:
        return f"{name}: no exercises, nothing to grade"
    if report.get("submitted") is False:
        return f"{name}: NOT SUBMITTED: 0/{report['max_score']} exercises"
    out = [f"{name}: {report['score']}/{report['max_score']} exercises passed ({report['percent']:g}%) "
           f"[{report['seconds']:.1f} s]"]
    for r in report["exercises"]:
        if r["passed"]:
            out.append(f"  PASSED  {r['exercise']}  ({r['function']})" + (f": {r['message']}" if r["message"] else ""))
            continue
        out.append(f"  FAILED  {r['exercise']}  ({r['function']}): {r['message']}")
        said = set()
        for c in r.get("checks", []):
            if c["passed"] or c["message"].startswith("not run"):
                continue
            if c.get("expected") is None and c["message"] in said:   # the same exception: said once
                out.append(f"      check '{c['check']}': the same error")
                continue
            said.add(c["message"])
            out.append(f"      check '{c['check']}': {c['message']}")
            if c.get("expected") is not None:
                out.append(f"        expected:  {c['expected']}")
                out.append(f"        obtained:  {c['obtained']}")
            if c.get("tolerance"):
                out.append(f"        tolerance: {c['tolerance']}")
    return "\n".join(out)


def _submissions(paths) -> list[tuple[Path, str]]:
    """(notebook, student) for every notebook to grade; the student is the folder below a given folder that holds
    it (``submissions/alice/01_x.ipynb`` -> ``alice``), "" for a notebook given by itself or at the top."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            out += [(q, q.parent.relative_to(p).as_posix() if q.parent != p else "")
                    for q in sorted(p.rglob("*.ipynb")) if ".ipynb_checkpoints" not in q.parts]
        else:
            out.append((p, ""))
    return out


#: The columns of ``--csv``: one row per notebook, for a gradebook.
CSV_COLUMNS = ("student", "notebook", "score", "max_score", "percent", "status", "failed", "error")


def gradebook_rows(reports) -> list[dict]:
    """The ``--csv`` rows of graded reports (each with its ``student``): status is passed, failed, nothing to
    grade or cannot grade; ``failed`` lists the exercises not passed."""
    rows = []
    for r in reports:
        status = ("cannot grade" if not r["readable"] else "nothing to grade" if r["skipped"] else
                  "not submitted" if r.get("submitted") is False else "passed" if r["passed"] else "failed")
        rows.append({"student": r.get("student", ""), "notebook": Path(r["notebook"]).name, "score": r["score"],
                     "max_score": r["max_score"], "percent": r["percent"], "status": status,
                     "failed": " ".join(e["exercise"] for e in r["exercises"] if not e["passed"]),
                     "error": r["error"] or ""})
    return rows


def _check_csv_target(path: Path) -> None:
    """An earlier gradebook may be replaced; any other file at ``path`` is refused (it may be the instructor's)."""
    header = ",".join(CSV_COLUMNS)
    if path.exists() and (not path.is_file() or path.read_text(errors="replace").split("\n", 1)[0].strip() != header):
        raise FileExistsError(f"{path} exists and is not a gradebook that meshae.grade wrote; choose another --csv")


def _write_csv(path: Path, rows) -> None:
    """The gradebook (:data:`CSV_COLUMNS`), written through a temporary file."""
    import csv
    import io as _io

    from .io import write_atomic

    _check_csv_target(path)
    buffer = _io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, buffer.getvalue().encode())


def _read_manifest(path: Path) -> dict:
    """{notebook file name: max_score} of an ``exercises.json``, for the notebooks that have exercises."""
    entries = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(entries, list) or not all(isinstance(e, dict) and "notebook" in e for e in entries):
        raise ValueError("not an exercises.json written by meshae.assignments (a list of {notebook, exercises, "
                         "max_score})")
    return {str(e["notebook"]): int(e.get("max_score", 0)) for e in entries if int(e.get("max_score", 0)) > 0}


def _not_submitted(reports, manifest: dict) -> list[dict]:
    """A zero report for every notebook of ``manifest`` that a student (a sub-folder, or the top) did not hand in."""
    handed = {}
    for r in reports:
        handed.setdefault(r.get("student", ""), set()).add(Path(r["notebook"]).name)
    return [{"notebook": f"{student}/{name}" if student else name, "student": student, "readable": True,
             "skipped": False, "submitted": False, "error": "not submitted", "score": 0, "max_score": points,
             "percent": 0.0, "passed": False, "exercises": [], "seconds": 0.0}
            for student, names in sorted(handed.items()) for name, points in sorted(manifest.items())
            if name not in names]


def _students(reports) -> dict:
    """Per student (of a class folder): the sum of scores and of maximum scores over their notebooks."""
    out = {}
    for r in reports:
        if r.get("student"):
            s = out.setdefault(r["student"], {"score": 0, "max_score": 0, "notebooks": 0})
            s["score"] += r["score"]
            s["max_score"] += r["max_score"]
            s["notebooks"] += 1
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m meshae.grade", description=(
        "Grade the exercises of course notebooks with the reference checks of meshae.checks."))
    parser.add_argument("paths", nargs="+", help="notebooks, or folders searched recursively for *.ipynb")
    parser.add_argument("--json", action="store_true", help="print a machine-readable report")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT,
                        help=f"seconds per exercise (default {DEFAULT_TIMEOUT:g})")
    parser.add_argument("--jobs", type=int, default=1, help="notebooks graded in parallel (default 1)")
    parser.add_argument("--kernel", default=None, help="Jupyter kernel name (default: meshae, else python3)")
    parser.add_argument("--csv", type=Path, metavar="FILE", help="also write a gradebook: one row per notebook "
                        f"({', '.join(CSV_COLUMNS)})")
    parser.add_argument("--expect", type=Path, metavar="EXERCISES_JSON", help="the assignment's exercises.json "
                        "(written by meshae.assignments): a notebook with exercises that a student's folder lacks is "
                        "reported as not submitted, 0 of its points")
    args = parser.parse_args(argv)
    try:
        manifest = _read_manifest(args.expect) if args.expect is not None else None
    except (OSError, ValueError) as err:
        print(f"meshae.grade: --expect {args.expect}: {err}", file=sys.stderr)
        return 2
    submissions = _submissions(args.paths)
    paths = [p for p, _ in submissions]
    if args.csv is not None:   # checked before grading, which may take minutes
        try:
            _check_csv_target(args.csv)
        except FileExistsError as err:
            print(f"meshae.grade: {err}", file=sys.stderr)
            return 2
    if not paths:
        print(f"meshae.grade: no notebooks in {' '.join(args.paths)}", file=sys.stderr)
        return 2
    try:
        grading_kernel(args.kernel)
    except RuntimeError as err:
        print(f"meshae.grade: {err}", file=sys.stderr)
        return 2

    done = []

    def one(p):
        report = grade_notebook(p, timeout=args.timeout, kernel=args.kernel)
        done.append(p)
        if len(paths) > 1:   # progress, in the order they finish; the reports follow in the order given
            print(f"meshae.grade: {len(done)}/{len(paths)} graded ({p}, {report['seconds']:.1f} s)", file=sys.stderr,
                  flush=True)
        return report

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        reports = list(pool.map(one, paths))
    for report, (_, student) in zip(reports, submissions):
        report["student"] = student
    if manifest is not None:
        reports += _not_submitted(reports, manifest)
    if args.csv is not None:
        try:
            _write_csv(args.csv, gradebook_rows(reports))
        except (OSError, FileExistsError) as err:
            print(f"meshae.grade: {err}", file=sys.stderr)
            return 2
    several = len(reports) > 1 or any(Path(p).is_dir() for p in args.paths)
    if not args.json:
        for report in reports:
            print(format_report(report), flush=True)
    if args.json:
        if several:
            graded = [r for r in reports if r["readable"] and not r["skipped"]]
            doc = {"submissions": reports, "count": len(reports),
                   "mean_percent": round(sum(r["percent"] for r in graded) / len(graded), 1) if graded else 0.0,
                   "students": _students(reports)}
        else:
            doc = reports[0]
        print(json.dumps(doc, indent=1))
    elif several:
        skipped = sum(r["skipped"] for r in reports)
        missing = sum(r.get("submitted") is False for r in reports)
        print(f"{len(reports)} notebooks: {sum(r['passed'] and not r['skipped'] for r in reports)} fully passed, "
              f"{sum(not r['readable'] for r in reports)} could not be graded"
              + (f", {skipped} without exercises (nothing to grade)" if skipped else "")
              + (f", {missing} not submitted" if missing else ""))
    if any(not r["readable"] for r in reports):
        return 2
    return 0 if all(r["passed"] for r in reports) else 1


if __name__ == "__main__":
    raise SystemExit(main())
