"""The course's tooling, beside the method: nothing in ``meshae``'s other modules imports it.

- :mod:`meshae.course.selfcheck`: how a notebook proves its didactic code equals the library's;
- :mod:`meshae.course.checks`: the reference checks of the exercises, run by each graded test cell;
- :mod:`meshae.course.assignments`: the notebooks as nbgrader source notebooks (the metadata scheme), the student
  versions by ``nbgrader generate_assignment`` (``make assignments``);
- :mod:`meshae.course.grade`: a class folder graded by ``nbgrader autograde`` (``make grade``);
- :mod:`meshae.course.outputs`: the notebooks executed in place with stamped outputs (``make run``).
"""
