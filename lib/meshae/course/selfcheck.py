"""How a notebook proves that what it built is what the library exports.

The library (``lib/meshae``) is the one source of code. A notebook builds a
didactic version of a function step by step, then calls
:func:`assert_matches_library` on the same inputs before it switches to the
library's version. ``tests/test_repository.py``
(``test_notebook_functions_named_like_the_library_are_checked_against_it``)
fails when a notebook defines a function named like a library export without
this check, so the two cannot drift apart unnoticed.
"""

from __future__ import annotations

import numpy as np


def assert_matches_library(mine, library, *args, rtol: float = 1e-10, atol: float = 1e-12, **kwargs):
    """Run ``mine`` and ``library`` on the same arguments and assert equal results.

    Results may be arrays, scalars, or (nested) tuples/lists/dicts of them; they are
    compared with ``numpy.testing.assert_allclose(rtol, atol)``. Returns the
    library's result, so a notebook can go on with it.
    """
    ours = mine(*args, **kwargs)
    theirs = library(*args, **kwargs)
    name = getattr(library, "__qualname__", repr(library))
    _compare(ours, theirs, rtol, atol, f"{name}(...)")
    print(f"ok: the notebook's {getattr(mine, '__name__', 'function')} matches "
          f"{getattr(library, '__module__', '')}.{name} (rtol={rtol:g}, atol={atol:g})")
    return theirs


def _compare(ours, theirs, rtol, atol, where):
    if isinstance(theirs, dict):
        assert isinstance(ours, dict) and set(ours) == set(theirs), f"{where}: different keys"
        for key in theirs:
            _compare(ours[key], theirs[key], rtol, atol, f"{where}[{key!r}]")
    elif isinstance(theirs, (tuple, list)):
        assert isinstance(ours, (tuple, list)) and len(ours) == len(theirs), f"{where}: different lengths"
        for i, (a, b) in enumerate(zip(ours, theirs)):
            _compare(a, b, rtol, atol, f"{where}[{i}]")
    else:
        a, b = np.asarray(ours), np.asarray(theirs)
        assert a.shape == b.shape, f"{where}: shape {a.shape} differs from the library's {b.shape}"
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=f"{where} differs from the library")
