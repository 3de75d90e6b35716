"""Grade a class folder with nbgrader: ``python -m meshae.course.grade SUBMISSIONS`` (``make grade``).

``SUBMISSIONS`` holds one folder per student (``submissions/alice/01_deformation_gradient.ipynb``); a notebook
at its top is graded as the student ``submission``. This lays out an nbgrader course (see
:mod:`meshae.course.assignments`) with the solution notebooks as the source and the submissions under
``submitted/<student>/<assignment>/``, then runs nbgrader: ``generate_assignment`` (the gradebook learns the
graded cells and their checksums), ``autograde`` (each submission executed in a fresh kernel, the locked graded
cells restored from the source, each graded cell scored: its points when it raises nothing, else 0) and
``export`` (the gradebook as CSV). A notebook a student did not hand in scores 0 of its points.

The feedback a student acts on is the output of each graded test cell (:func:`meshae.course.checks.grade`), kept
in the course folder's ``autograded/``; ``nbgrader generate_feedback`` there renders it as HTML.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

from .assignments import ASSIGNMENT, NotebookError, course_folder, exercises, nbgrader, read_notebook

TOP_LEVEL_STUDENT = "submission"


def _submissions(folder: Path) -> dict[str, list[Path]]:
    """{student: notebooks} of a submissions folder (checkpoints skipped)."""
    out: dict[str, list[Path]] = {}
    for path in sorted(folder.rglob("*.ipynb")):
        if ".ipynb_checkpoints" in path.parts:
            continue
        student = path.parent.relative_to(folder).parts[0] if path.parent != folder else TOP_LEVEL_STUDENT
        out.setdefault(student, []).append(path)
    return out


def submit(root: Path, submissions: dict[str, list[Path]], assignment: str = ASSIGNMENT) -> None:
    """Copy each student's notebooks to ``root/submitted/<student>/<assignment>/``."""
    for student, paths in submissions.items():
        target = root / "submitted" / student / assignment
        target.mkdir(parents=True, exist_ok=True)
        for path in paths:
            shutil.copyfile(path, target / path.name)


def scores(root: Path, assignment: str = ASSIGNMENT) -> list[dict]:
    """Per student and notebook of the gradebook: {"student", "notebook", "score", "max_score"}."""
    from nbgrader.api import Gradebook, MissingEntry

    rows = []
    with Gradebook(f"sqlite:///{root / 'gradebook.db'}") as gb:
        notebooks = [nb.name for nb in gb.find_assignment(assignment).notebooks]
        for student in sorted(s.id for s in gb.students):
            for name in notebooks:
                try:
                    sub = gb.find_submission_notebook(name, assignment, student)
                    score, max_score = sub.score, sub.max_score
                except MissingEntry:   # not handed in: no submission entry
                    score, max_score = 0.0, gb.find_notebook(name, assignment).max_score
                rows.append({"student": student, "notebook": f"{name}.ipynb", "score": score,
                             "max_score": max_score})
    return rows


def grade_folder(folder, sources, course, assignment: str = ASSIGNMENT) -> list[dict]:
    """Grade the submissions of ``folder`` against the solution notebooks ``sources`` in the nbgrader course
    ``course`` (made if missing); :func:`scores`. ``course/grades.csv`` is nbgrader's export."""
    root = course_folder(course, sources, assignment)
    submit(root, _submissions(Path(folder)), assignment)
    nbgrader(root, "generate_assignment", assignment, "--force")
    nbgrader(root, "autograde", assignment, "--create", "--force")
    nbgrader(root, "export", "--to", str(root / "grades.csv"))
    return scores(root, assignment)


def _graded_sources(paths) -> list[Path]:
    """The solution notebooks that have exercises (the others have nothing to grade)."""
    out = []
    for p in map(Path, paths):
        for q in sorted(p.glob("[0-9][0-9]_*.ipynb")) if p.is_dir() else [p]:
            if exercises(read_notebook(q)):
                out.append(q)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m meshae.course.grade", description=(
        "Grade a folder of submissions (one sub-folder per student) with nbgrader autograde."))
    parser.add_argument("submissions", type=Path, help="folder of submissions, one sub-folder per student")
    parser.add_argument("--source", nargs="+", default=["notebooks"], help="solution notebooks or folders")
    parser.add_argument("--course", type=Path, default=None,
                        help="the nbgrader course folder to keep (gradebook.db, autograded/, grades.csv); "
                             "default: a temporary one")
    parser.add_argument("--csv", type=Path, default=None, help="copy nbgrader's grades.csv here")
    args = parser.parse_args(argv)
    if not _submissions(args.submissions):
        print(f"meshae.course.grade: no notebooks in {args.submissions}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="meshae-grading-") as tmp:
        course = args.course or Path(tmp)
        try:
            rows = grade_folder(args.submissions, _graded_sources(args.source), course)
        except NotebookError as err:
            print(f"meshae.course.grade: {err}", file=sys.stderr)
            return 2
        if args.csv is not None:
            shutil.copyfile(Path(course) / "grades.csv", args.csv)
    print(json.dumps({"assignment": ASSIGNMENT, "scores": rows}, indent=1))
    return 0 if all(r["score"] == r["max_score"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
