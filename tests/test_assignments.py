"""Assignments and the autograder: generated student notebooks, grading in a fresh kernel, exit codes.

The solution notebooks score 100%; the generated student notebooks score 0 with a message per exercise and
execute top to bottom; one solved exercise scores exactly one; an endless loop is stopped by the time limit;
nothing of a solution region reaches the student files.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from meshae import assignments as asg
from meshae import checks, grade

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
WITH_EXERCISES = [p for p in NOTEBOOKS if asg.exercises(asg.read_notebook(p))]


def _grade_all(paths, timeout=60):
    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(lambda p: grade.grade_notebook(p, timeout=timeout), paths))


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("assignments")
    manifest = asg.generate_assignments(NOTEBOOKS, out)
    return out, manifest


def test_every_notebook_with_exercises_matches_the_registry():
    assert len(WITH_EXERCISES) >= 7
    seen = {}
    for path in WITH_EXERCISES:
        nb = asg.read_notebook(path)
        for e in asg.exercises(nb, path.name):
            assert e.name in checks.EXERCISES, f"{path.name}: exercise {e.name} has no checks"
            ex = checks.EXERCISES[e.name]
            assert e.function == ex.function, f"{path.name}: {e.name} marks {e.function}, registry {ex.function}"
            assert path.name.startswith(ex.notebook + "_"), (path.name, ex.notebook)
            assert e.name not in seen, f"{e.name} in {seen.get(e.name)} and {path.name}"
            seen[e.name] = path.name
        assert not asg.missing_tags(nb), f"{path.name}: cells lack requires: tags: {asg.missing_tags(nb)}"


def test_the_solution_notebooks_score_100_percent():
    reports = _grade_all(WITH_EXERCISES)
    for r in reports:
        bad = [(e["exercise"], e["message"], [c["message"] for c in e["checks"] if not c["passed"]])
               for e in r["exercises"] if not e["passed"]]
        assert r["readable"] and r["percent"] == 100.0 and r["passed"], (r["notebook"], bad)
        assert r["seconds"] < 30, f"grading {r['notebook']} took {r['seconds']} s"


def test_fresh_student_notebooks_score_zero_with_a_message_each(generated):
    out, manifest = generated
    paths = [out / m["notebook"] for m in manifest if m["exercises"]]
    reports = _grade_all(paths)
    for r, m in zip(reports, [m for m in manifest if m["exercises"]]):
        assert r["readable"] and r["score"] == 0 and r["max_score"] == len(m["exercises"]) > 0, r
        for e in r["exercises"]:
            assert e["status"] == "open" and "NotImplementedError" in e["message"], e
        text = grade.format_report(r)
        assert text.count("FAILED") == len(m["exercises"])


def test_generated_files_hold_no_solution_text(generated):
    out, manifest = generated
    for path in WITH_EXERCISES:
        nb = asg.read_notebook(path)
        regions = {(e.cell, k) for e in asg.exercises(nb) for b, end in e.regions for k in range(b, end + 1)}
        # lines the notebook also shows outside the markers (notebook 07 builds its function step by step first)
        outside = "\n".join(ln for i, c in enumerate(nb["cells"])
                            for k, ln in enumerate(asg.cell_source(c).splitlines()) if (i, k) not in regions)
        secret = [ln for ln in asg.solution_lines(nb) if ln not in outside and len(ln) > 8]
        assert secret, path.name
        text = (out / path.name).read_text()
        student = [ln.strip() for c in json.loads(text)["cells"] for ln in asg.cell_source(c).splitlines()]
        leaked = [ln for ln in secret if ln in student or json.dumps(ln)[1:-1] in text]
        assert not leaked, f"{path.name}: solution lines in the student notebook: {leaked[:3]}"
        assert asg.BEGIN not in text and asg.END not in text


def test_the_rest_of_the_notebook_is_unchanged_and_clean(generated):
    out, _ = generated
    for path in NOTEBOOKS:
        nb, student = asg.read_notebook(path), asg.read_notebook(out / path.name)
        cells = [c for c in student["cells"] if asg.SETUP_TAG not in asg.cell_tags(c)]
        assert len(cells) == len(nb["cells"]), path.name
        by_cell = {e.cell: e for e in asg.exercises(nb)}
        for i, (a, b) in enumerate(zip(nb["cells"], cells)):
            assert a.get("id") == b.get("id") and asg.cell_tags(a) == asg.cell_tags(b)
            if b["cell_type"] == "code":
                assert b["outputs"] == [] and b["execution_count"] is None
            if i in by_cell:
                assert "raise NotImplementedError" in asg.cell_source(b) and "# YOUR CODE HERE" in asg.cell_source(b)
            elif asg.requirements_of(a):
                assert asg.cell_source(b) == f"%%requires {' '.join(asg.requirements_of(a))}\n" + asg.cell_source(a)
            else:
                assert asg.cell_source(a) == asg.cell_source(b), (path.name, i)


def test_blank_keeps_the_def_and_the_task_and_indents_the_stub():
    text = "def f(x):\n    # the task\n    ### BEGIN SOLUTION\n    y = x + 1\n    return y\n    ### END SOLUTION\n"
    stub = "def f(x):\n    # the task\n    # YOUR CODE HERE\n    raise NotImplementedError\n"
    assert asg.blank_solutions(text) == stub
    with pytest.raises(asg.NotebookError, match="never closed"):
        asg.blank_solutions("### BEGIN SOLUTION\nx = 1\n")
    # markers inside a nested block: the stub takes their indentation
    nested = "def f(x):\n    if x:\n        ### BEGIN SOLUTION\n        return 1\n        ### END SOLUTION\n"
    assert asg.blank_solutions(nested) == ("def f(x):\n    if x:\n        # YOUR CODE HERE\n"
                                           "        raise NotImplementedError\n")


def test_solution_lines_and_is_open():
    cell = nbformat.v4.new_code_cell("def f(x):\n    ### BEGIN SOLUTION\n    y = x + 1\n\n    return y\n"
                                     "    ### END SOLUTION\n", metadata={"tags": ["exercise:f"]})
    nb = nbformat.v4.new_notebook(cells=[cell])
    assert asg.solution_lines(nb) == ["y = x + 1", "return y"]        # the first line after BEGIN included

    def solved(x):
        return x + 1

    def still_open(x):
        raise NotImplementedError

    assert asg.is_open("f", {}) and asg.is_open("f", {"f": still_open}) and not asg.is_open("f", {"f": solved})


def test_a_solution_above_a_leftover_stub_is_not_open():
    """Students often type their code above '# YOUR CODE HERE' and leave the raise under their return; the grader
    passes that function, so the notebook must not skip the cells that need it as if it were open."""
    def above_the_stub(x):
        return x + 1
        # YOUR CODE HERE
        raise NotImplementedError

    def guards_a_case(x):
        if x is None:
            raise NotImplementedError("x must be given")
        return x + 1

    def half_done(x):
        y = x + 1  # noqa: F841
        # YOUR CODE HERE
        raise NotImplementedError

    def nested_stub(x):
        def inner():
            raise NotImplementedError
        return inner

    assert not asg.is_open("f", {"f": above_the_stub}) and not asg.is_open("f", {"f": guards_a_case})
    assert asg.is_open("f", {"f": half_done}) and asg.is_open("f", {"f": nested_stub})


def _solve(student: dict, solution: dict, name: str) -> dict:
    """The student notebook with exercise ``name``'s cell replaced by the solution's."""
    src = next(asg.cell_source(c) for c in solution["cells"] if asg.exercise_of(c) == name)
    for c in student["cells"]:
        if asg.exercise_of(c) == name:
            asg.set_cell_source(c, src)
    return student


def test_one_solved_exercise_scores_exactly_one(generated, tmp_path):
    out, _ = generated
    name = "01_deformation_gradient.ipynb"
    nb = _solve(asg.read_notebook(out / name), asg.read_notebook(ROOT / "notebooks" / name), "polar")
    asg.write_notebook(nb, tmp_path / name)
    r = grade.grade_notebook(tmp_path / name)
    status = {e["exercise"]: e["status"] for e in r["exercises"]}
    assert r["score"] == 1 and r["max_score"] == 2 and status == {"polar": "passed", "deformation_gradients": "open"}
    assert not r["passed"] and r["percent"] == 50.0             # half done is not passed
    assert grade.main([str(tmp_path / name)]) == 1


def test_an_exercise_the_grader_has_no_checks_for_counts_against_the_score(tmp_path):
    name = "08_synthesis.ipynb"
    nb = asg.read_notebook(ROOT / "notebooks" / name)                 # the solution: its exercise passes
    nb["cells"].append(nbformat.v4.new_code_cell("def bogus():\n    ### BEGIN SOLUTION\n    return 1\n"
                                                 "    ### END SOLUTION\n", metadata={"tags": ["exercise:bogus"]}))
    asg.write_notebook(nb, tmp_path / name)
    r = grade.grade_notebook(tmp_path / name)
    by = {e["exercise"]: e for e in r["exercises"]}
    assert r["score"] == 1 and r["max_score"] == 2 and r["percent"] == 50.0 and not r["passed"]
    assert by["bogus"]["status"] == "error" and "no checks for exercise 'bogus'" in by["bogus"]["message"]


# The time-limit tests: an endless loop in notebook 01's first exercise, the second (polar) solved. Its checks take
# milliseconds, so the short limits that keep these tests quick stop the loop but never the correct answer, however
# loaded the machine (omega's checks, in an earlier version of these tests, take 2.4 s on a quiet one).
LOOPED_NOTEBOOK, LOOPED, SOLVED = "01_deformation_gradient.ipynb", "deformation_gradients", "polar"


def _with_loop(generated, tmp_path, edit) -> Path:
    """The student notebook 01 with ``SOLVED`` solved and ``edit(source)`` applied to the ``LOOPED`` cell."""
    out, _ = generated
    nb = _solve(asg.read_notebook(out / LOOPED_NOTEBOOK), asg.read_notebook(ROOT / "notebooks" / LOOPED_NOTEBOOK),
                SOLVED)
    for c in nb["cells"]:
        if asg.exercise_of(c) == LOOPED:
            asg.set_cell_source(c, edit(asg.cell_source(c)))
    asg.write_notebook(nb, tmp_path / LOOPED_NOTEBOOK)
    return tmp_path / LOOPED_NOTEBOOK


# code that ignores SIGINT: only a restart of its kernel stops it (after grade.INTERRUPT_GRACE, shortened here)
STUBBORN = "import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nwhile True:\n    pass\n"


def test_code_that_ignores_the_interrupt_gets_a_fresh_kernel_and_the_rest_is_still_graded(generated, tmp_path,
                                                                                           monkeypatch):
    """An answer that ignores the interrupt is stopped by restarting the kernel; the notebook's definitions are
    then run again, so that the next exercise is graded as if nothing had happened."""
    monkeypatch.setattr(grade, "INTERRUPT_GRACE", 2.0)
    stubborn = STUBBORN.replace("\n", "\n    ").rstrip()
    path = _with_loop(generated, tmp_path, lambda src: src.replace("raise NotImplementedError", stubborn))
    r = grade.grade_notebook(path, timeout=3)
    by = {e["exercise"]: e for e in r["exercises"]}
    assert by[LOOPED]["status"] == "timeout", by[LOOPED]
    assert by[SOLVED]["passed"] and r["score"] == 1, by[SOLVED]


def test_an_endless_loop_is_stopped_and_the_next_exercise_still_graded(generated, tmp_path):
    path = _with_loop(generated, tmp_path,
                      lambda src: src.replace("raise NotImplementedError", "while True:\n        pass"))
    r = grade.grade_notebook(path, timeout=3)
    by = {e["exercise"]: e for e in r["exercises"]}
    assert by[LOOPED]["status"] == "timeout" and "time limit of 3 s" in by[LOOPED]["message"]
    assert by[SOLVED]["passed"] and r["score"] == 1


def test_a_wrong_answer_reports_the_check_expected_and_obtained(generated, tmp_path):
    out, _ = generated
    name = "08_synthesis.ipynb"
    nb = asg.read_notebook(out / name)
    for c in nb["cells"]:
        if asg.exercise_of(c) == "synthesis_code":
            asg.set_cell_source(c, asg.cell_source(c).replace("raise NotImplementedError",
                                                    "return comps[0].reference_latent * 0"))
    asg.write_notebook(nb, tmp_path / name)
    r = grade.grade_notebook(tmp_path / name)
    text = grade.format_report(r)
    assert r["score"] == 0 and "check 'w = 0 and w = 1'" in text and "expected:" in text and "obtained:" in text
    assert "tolerance:" in text


def test_the_grader_helpers_on_their_own(tmp_path):
    assert grade.setup_limit(60) == 120 and grade.setup_limit(5) == grade.SETUP_TIMEOUT_MIN == 30
    assert grade.expected_exercises("01_deformation_gradient.ipynb") == ["deformation_gradients", "polar"]
    assert grade.expected_exercises("alice_2024_01.ipynb") == []                 # no course number at the start
    assert grade.expected_exercises("x.ipynb", [asg.ExerciseCell("omega", 0, "omega")]) == ["support_weights",
                                                                                           "omega"]
    bad = tmp_path / "bad.json"
    for text in ('{"notebook": "01.ipynb"}', '["01.ipynb"]'):
        bad.write_text(text)
        with pytest.raises(ValueError, match="not an exercises.json"):
            grade._read_manifest(bad)
        assert grade.main([str(ROOT / "notebooks" / "00_datasets.ipynb"), "--expect", str(bad)]) == 2
    with pytest.raises(FileExistsError):
        grade._check_csv_target(tmp_path)                                       # a folder: refused up front
    crlf = tmp_path / "old.csv"
    crlf.write_bytes((",".join(grade.CSV_COLUMNS) + "\r\n").encode())
    grade._check_csv_target(crlf)                                               # an earlier gradebook, CRLF
    reports = [{"notebook": "01.ipynb", "student": "", "score": 1, "max_score": 2},
               {"notebook": "a/01.ipynb", "student": "a", "score": 2, "max_score": 2}]
    assert grade._students(reports) == {"a": {"score": 2, "max_score": 2, "notebooks": 1}}


def test_one_exception_in_every_check_is_printed_once():
    boom = "polar raised TypeError: bad operand (in polar, <cell> line 3: return T @ 2)"
    report = {"notebook": "01.ipynb", "readable": True, "skipped": False, "score": 0, "max_score": 1,
              "percent": 0.0, "seconds": 1.0, "exercises": [
                  {"exercise": "polar", "function": "polar", "passed": False, "message": "3 of 3 checks failed",
                   "checks": [{"check": n, "passed": False, "message": boom, "expected": None, "obtained": None,
                               "tolerance": None} for n in ("a", "b", "c")]}]}
    text = grade.format_report(report)
    assert text.count(boom) == 1 and text.count("the same error") == 2 and "check 'c': the same error" in text


def _cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "meshae.grade", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_cli_exit_codes_and_json_for_a_folder(generated, tmp_path, capsys):
    out, _ = generated
    (tmp_path / "bad.ipynb").write_text("{not json")
    res = _cli(tmp_path / "missing.ipynb")
    assert res.returncode == 2 and "no such file" in res.stdout, (res.stdout, res.stderr)
    res = _cli(tmp_path / "bad.ipynb", ROOT / "notebooks" / "00_datasets.ipynb")
    assert res.returncode == 2 and res.stdout.count("CANNOT GRADE") == 1, (res.stdout, res.stderr)
    assert "not a readable notebook" in res.stdout and "00_datasets.ipynb: no exercises, nothing to grade" in res.stdout
    # the handed-out folder comes back whole: its notebooks without exercises are no error
    res = _cli(ROOT / "notebooks" / "00_datasets.ipynb", ROOT / "notebooks" / "10_control_points.ipynb")
    assert res.returncode == 0 and "2 without exercises (nothing to grade)" in res.stdout, res.stdout
    subs = tmp_path / "submissions"
    name = "08_synthesis.ipynb"
    for who, src in (("alice", ROOT / "notebooks" / name), ("bob", out / name)):
        (subs / who).mkdir(parents=True)
        (subs / who / name).write_text((src).read_text())
    res = _cli(subs, "--json", "--jobs", "2")
    assert res.returncode == 1, res.stderr
    doc = json.loads(res.stdout)
    scores = {Path(s["notebook"]).parent.name: s["score"] for s in doc["submissions"]}
    assert scores == {"alice": 1, "bob": 0} and doc["count"] == 2 and doc["mean_percent"] == 50.0
    # a submission that cannot be read is reported (exit 2) and left out of the mean, not counted as a zero
    (subs / "carol").mkdir()
    (subs / "carol" / name).write_text("{not json")
    res = _cli(subs, "--json")
    doc = json.loads(res.stdout)
    assert res.returncode == 2 and doc["count"] == 3 and doc["mean_percent"] == 50.0, res.stdout
    assert grade.main([str(subs / "alice" / name), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["percent"] == 100.0


def test_an_exercise_that_lost_its_tag_or_its_cell_still_counts(generated, tmp_path):
    """The score counts the exercises the course notebook holds (by its number), not the tags a submission kept:
    a function whose cell lost its tag is graded where it is, a deleted one scores 0 out of the same total."""
    out, _ = generated
    name = "01_deformation_gradient.ipynb"
    nb = _solve(asg.read_notebook(out / name), asg.read_notebook(ROOT / "notebooks" / name), "polar")
    cell = next(c for c in nb["cells"] if asg.exercise_of(c) == "polar")
    cell["metadata"]["tags"] = []                                     # rewritten in a fresh cell, say
    asg.set_cell_source(cell, "\n".join(ln for ln in asg.cell_source(cell).splitlines() if "SOLUTION" not in ln))
    for renamed in (name, "alice_homework_1.ipynb"):                 # an LMS may rename the file
        asg.write_notebook(nb, tmp_path / "untagged" / renamed)
        r = grade.grade_notebook(tmp_path / "untagged" / renamed)
        by = {e["exercise"]: e for e in r["exercises"]}
        assert r["max_score"] == 2 and r["score"] == 1 and by["polar"]["passed"], r
        assert "no cell is tagged exercise:polar: graded the function polar" in by["polar"]["message"]
        assert "PASSED  polar  (polar): no cell is tagged" in grade.format_report(r)
    for c in nb["cells"]:                                              # every tag lost (an editor that drops them)
        if asg.exercise_of(c) == "deformation_gradients":
            c["metadata"]["tags"] = []
            asg.set_cell_source(c, "\n".join(ln for ln in asg.cell_source(c).splitlines() if "SOLUTION" not in ln))
    asg.write_notebook(nb, tmp_path / "bare" / name)
    r = grade.grade_notebook(tmp_path / "bare" / name)
    assert not r["skipped"] and r["max_score"] == 2 and r["score"] == 1 and not r["passed"], r
    nb["cells"].remove(cell)                                          # deleted
    asg.write_notebook(nb, tmp_path / "deleted" / name)
    r = grade.grade_notebook(tmp_path / "deleted" / name)
    by = {e["exercise"]: e for e in r["exercises"]}
    assert r["max_score"] == 2 and r["score"] == 0 and by["polar"]["status"] == "missing"
    assert "no function polar" in by["polar"]["message"] and "was the exercise deleted" in by["polar"]["message"]
    (tmp_path / "broken" / name).parent.mkdir()
    (tmp_path / "broken" / name).write_text("{not json")
    assert grade.grade_notebook(tmp_path / "broken" / name)["max_score"] == 2   # what it was worth


@pytest.mark.parametrize("loop", ["while True:\n    pass\n", STUBBORN], ids=["interrupted", "ignores-sigint"])
def test_a_loop_at_the_top_of_an_exercise_cell_fails_that_exercise_only(generated, tmp_path, monkeypatch, loop):
    """A cell that never finishes defining is stopped after the definitions' time limit (twice --timeout, at
    least SETUP_TIMEOUT_MIN), named, and charged to its own exercise; the other exercise is still graded. A loop
    that ignores the interrupt costs a kernel restart, after which the definitions run again without that cell."""
    monkeypatch.setattr(grade, "SETUP_TIMEOUT_MIN", 10.0)   # the limit of every definitions cell: the imports too
    monkeypatch.setattr(grade, "INTERRUPT_GRACE", 2.0)
    path = _with_loop(generated, tmp_path, lambda src: loop + src)
    r = grade.grade_notebook(path, timeout=1)
    by = {e["exercise"]: e for e in r["exercises"]}
    assert by[SOLVED]["passed"] and r["score"] == 1, by[SOLVED]
    assert by[LOOPED]["status"] == "missing", by[LOOPED]
    assert f"the exercise:{LOOPED} cell (cell" in by[LOOPED]["message"]
    assert "did not finish within 10 s" in by[LOOPED]["message"]


def test_assignments_never_write_over_the_solution_notebooks(tmp_path, monkeypatch):
    src = tmp_path / "course"
    src.mkdir()
    name = "01_deformation_gradient.ipynb"
    (src / name).write_bytes((ROOT / "notebooks" / name).read_bytes())
    before = (src / name).read_bytes()
    assert asg.main(["--out", str(src), str(src / name)]) == 2
    assert (src / name).read_bytes() == before and sorted(p.name for p in src.iterdir()) == [name]
    monkeypatch.chdir(src)                                             # the same file, spelt another way
    assert asg.main(["--out", ".", str((src / name).resolve())]) == 2 and (src / name).read_bytes() == before
    # a second batch into the same folder keeps the first listed in exercises.json, once, while it is there
    hw = tmp_path / "hw"
    five = ROOT / "notebooks" / "05_sparsity_weights.ipynb"
    asg.generate_assignments([src / name], hw)
    asg.generate_assignments([five], hw)
    asg.generate_assignments([five], hw)
    listed = json.loads((hw / "exercises.json").read_text())
    assert [(e["notebook"], e["max_score"]) for e in listed] == [(name, 2), ("05_sparsity_weights.ipynb", 2)]
    (hw / name).unlink()
    (hw / "exercises.json").write_text(json.dumps(listed))
    asg.generate_assignments([five], hw)
    assert [e["notebook"] for e in json.loads((hw / "exercises.json").read_text())] == [five.name]
    (hw / "exercises.json").write_text("{broken")
    asg.generate_assignments([five], hw)                               # an unreadable manifest is rewritten
    assert [e["notebook"] for e in json.loads((hw / "exercises.json").read_text())] == [five.name]


def test_a_class_folder_gives_a_gradebook_and_totals_per_student(generated, tmp_path):
    """--csv: one row per notebook, the student being the sub-folder; the JSON sums each student's notebooks;
    --expect adds what a student did not hand in as a zero of its points; an earlier gradebook is replaced, any
    other file at that path refused before grading."""
    out, _ = generated
    subs = tmp_path / "class"
    for who, folder, name in (("alice", ROOT / "notebooks", "08_synthesis.ipynb"),
                              ("alice", out, "05_sparsity_weights.ipynb"), ("bob", out, "08_synthesis.ipynb")):
        (subs / who).mkdir(parents=True, exist_ok=True)
        (subs / who / name).write_bytes((folder / name).read_bytes())
    (subs / "bob" / "00_datasets.ipynb").write_bytes((out / "00_datasets.ipynb").read_bytes())
    (subs / "carol").mkdir()
    (subs / "carol" / "01_deformation_gradient.ipynb").write_text("{not json")
    manifest = tmp_path / "exercises.json"
    manifest.write_text(json.dumps([{"notebook": "00_datasets.ipynb", "exercises": [], "max_score": 0},
                                    {"notebook": "05_sparsity_weights.ipynb", "exercises": ["a", "b"], "max_score": 2},
                                    {"notebook": "08_synthesis.ipynb", "exercises": ["c"], "max_score": 1}]))
    book = tmp_path / "grades.csv"
    res = _cli(subs, "--json", "--csv", book, "--expect", manifest, "--jobs", "2")
    assert res.returncode == 2, res.stderr                                        # carol's file
    assert "5/5 graded" in res.stderr                                             # progress while it runs
    rows = list(csv.DictReader(book.read_text().splitlines()))
    got = {(r["student"], r["notebook"]): (r["score"], r["max_score"], r["status"], r["failed"]) for r in rows}
    assert got == {("alice", "05_sparsity_weights.ipynb"): ("0", "2", "failed", "support_weights omega"),
                   ("alice", "08_synthesis.ipynb"): ("1", "1", "passed", ""),
                   ("bob", "00_datasets.ipynb"): ("0", "0", "nothing to grade", ""),
                   ("bob", "08_synthesis.ipynb"): ("0", "1", "failed", "synthesis_code"),
                   ("bob", "05_sparsity_weights.ipynb"): ("0", "2", "not submitted", ""),
                   ("carol", "01_deformation_gradient.ipynb"): ("0", "2", "cannot grade", ""),
                   ("carol", "05_sparsity_weights.ipynb"): ("0", "2", "not submitted", ""),
                   ("carol", "08_synthesis.ipynb"): ("0", "1", "not submitted", "")}, got
    assert "not a readable notebook" in next(r["error"] for r in rows if r["status"] == "cannot grade")
    doc = json.loads(res.stdout)
    assert doc["students"] == {"alice": {"score": 1, "max_score": 3, "notebooks": 2},
                               "bob": {"score": 0, "max_score": 3, "notebooks": 3},
                               "carol": {"score": 0, "max_score": 5, "notebooks": 3}}
    text = _cli(subs / "alice", "--csv", book, "--expect", manifest)
    assert text.returncode == 1 and len(book.read_text().splitlines()) == 3           # replaced: alice's two rows
    (tmp_path / "mine.csv").write_text("my own notes\n")
    res = _cli(subs / "alice", "--csv", tmp_path / "mine.csv")
    assert res.returncode == 2 and "not a gradebook that meshae.grade wrote" in res.stderr
    assert (tmp_path / "mine.csv").read_text() == "my own notes\n" and "graded" not in res.stderr   # refused first


#: What each exercise's statement (the markdown cell "> **Exercise `NAME`**") must tell a student who sees only the
#: notebook, because the checks depend on it: the names of the results, their order, the arguments' fields, the
#: cases beyond the notebook's own data.
STATEMENT_MUST_SAY = {
    "deformation_gradients": ["(N, V, 3, 3)", "one (V, 3) shape", "`deformed_length=False`"],
    "propagate": ["(N, V, 3)", "connected component", "`roots`"],
    "features": ["(N, V, 9)", "refinement"],
    "reconstruction_rhs": ["`geom.W`", "`geom.rest`", "(N, V, 3)"],
    "loss": ["`mm.LOSS_TERMS`", "`\"reconstruction\"`", "`\"omega\"`", "`\"z_penalty\"`", "`\"total\"`",
             "**unweighted**"],
    "components": ["`index`", "`latent`", "`strength`", "`distance`", "`center`", "`positions`", "strongest first",
                   "`reference` is the row"],
    "synthesis_code": ["`index`", "`latent`", "`reference_latent`", "latent index"],
}


def test_each_exercise_statement_says_what_its_checks_rely_on():
    statements = {}
    for path in WITH_EXERCISES:
        for cell in asg.read_notebook(path)["cells"]:
            text = asg.cell_source(cell)
            if cell["cell_type"] == "markdown" and text.startswith("> **Exercise `"):
                statements[text.split("`", 2)[1]] = (path.name, text)
    assert set(STATEMENT_MUST_SAY) <= set(statements) == set(checks.EXERCISES)
    for name, needed in STATEMENT_MUST_SAY.items():
        where, text = statements[name]
        missing = [n for n in needed if n not in text]
        assert not missing, f"{where}: the statement of exercise {name} does not say {missing}"


def test_a_missing_notebook_is_said_as_not_submitted():
    reports = [{"notebook": "bob/08_synthesis.ipynb", "student": "bob", "score": 1, "max_score": 1}]
    (missing,) = grade._not_submitted(reports, {"08_synthesis.ipynb": 1, "05_sparsity_weights.ipynb": 2})
    assert missing["notebook"] == "bob/05_sparsity_weights.ipynb" and missing["max_score"] == 2
    assert grade.format_report(missing) == "bob/05_sparsity_weights.ipynb: NOT SUBMITTED: 0/2 exercises"


def test_a_generated_student_notebook_executes_top_to_bottom(generated, monkeypatch):
    out, _ = generated
    monkeypatch.setenv("MESHAE_FAST", "1")
    path = out / "02_axis_angle_consistency.ipynb"
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name=grade.grading_kernel(), resources={"metadata": {"path": str(out)}}
                   ).execute()
    skipped = [c for c in nb.cells if c.cell_type == "code" and any(
        "exercise propagate is open: cell skipped" in o.get("text", "") for o in c.get("outputs", []))]
    assert len(skipped) == sum(1 for c in nb.cells if asg.requirements_of(c)) >= 1


def test_make_assignments_target():
    make = (ROOT / "Makefile").read_text()
    assert "\nassignments:" in make and "meshae.assignments" in make
    assert "assignments" in make.split(".PHONY:", 1)[1].split("\n", 1)[0]
    assert "assignments/" in (ROOT / ".gitignore").read_text().split()


def test_a_bare_raise_of_another_error_is_not_open():
    """Only the stub's own bare ``raise NotImplementedError`` keeps an exercise open; a finished function that
    guards a case with a bare ``raise ValueError`` is done (calling it open would skip every cell that needs it)."""
    def guards_with_a_bare_raise(x):
        if x is None:
            raise ValueError
        return x + 1

    assert not asg.is_open("f", {"f": guards_with_a_bare_raise})
