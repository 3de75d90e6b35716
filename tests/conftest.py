"""Fixtures shared by the unit tests."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

import meshae

_LIBRARY = str(Path(meshae.__file__).resolve().parent)


def count_library_lines(fn, *args, **kwargs):
    """Run ``fn(*args, **kwargs)``; return (its result, the number of Python lines of meshae's own modules it ran).

    The tests' guard against a Python loop per vertex, in place of a timing: the count is exact and the same on
    any machine, a loop per vertex makes it grow with V, and vectorised code's does not. (How fast the code is,
    against a floor, is for the scripts in benchmarks/.) Lines run inside numpy, scipy or libigl are not counted.
    """
    count = 0

    def local(frame, event, arg):
        nonlocal count
        if event == "line":
            count += 1
        return local

    def calls(frame, event, arg):
        return local if frame.f_code.co_filename.startswith(_LIBRARY) else None

    saved = sys.gettrace()
    sys.settrace(calls)
    try:
        result = fn(*args, **kwargs)
    finally:
        sys.settrace(saved)
    return result, count


@pytest.fixture
def library_lines():
    """:func:`count_library_lines`, for tests that guard against a Python loop per vertex."""
    return count_library_lines
