"""``rgbd-servo experiment paper``: the paper's §4 experiments (Figs. 10-14) re-run in the MuJoCo sim.

Every run is a deterministic lockstep run of the servo loop (``ServoSession`` + ``run_lockstep``)
from a seeded start, so the same seed gives the same numbers. Modules:

* :mod:`.cases` -- what is run: the seeded starts (camera offsets from the desired pose,
  10-20 cm / 10-30 deg, the block fully in view of both cameras), the pipelines (``rgbd``,
  ``planar``, ``traditional``), the laws (the classic constant gain, the project's default)
  and the :class:`~servo_app.experiments.cases.Case` list of a full or a ``--quick`` run;
* :mod:`.metrics` -- what a run's log rows and summary say: convergence (declared and true),
  the moving target's tracking, end-effector speed, the paper's Euler error angles, timing;
* :mod:`.run` -- one case as a lockstep run (perception CPU time measured per frame) and the
  whole plan with progress lines, and the acceptance check of a start;
* :mod:`.plots` -- the paper's figures (matplotlib, Agg);
* :mod:`.report` -- ``results.json``, the table beside the paper's numbers, ``report.md``
  and the convergence check;
* :mod:`.paper` -- the whole experiment: plan, runs, figures, report.

Units: m, rad, s in the data; mm, deg, ms where a key or a column says so.
"""
