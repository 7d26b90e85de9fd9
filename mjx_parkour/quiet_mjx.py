"""Imports ``mujoco.mjx`` with what it prints on stdout kept off stdout.

MJX prints "Failed to import warp: No module named 'warp'" (and the same for mujoco_warp) with
``print()`` when the optional warp package is absent. The CLIs' stdout carries their results
(evaluate's JSON row, the training lines), so their modules import this one before ``envs``.
Lines about a warp that is installed but broken go to stderr.
"""

import contextlib
import io
import sys

_printed = io.StringIO()
with contextlib.redirect_stdout(_printed):
    from mujoco import mjx  # noqa: F401  (imported for its side effect, once per process)

for _line in _printed.getvalue().splitlines():
    if "No module named 'warp'" not in _line:
        print(_line, file=sys.stderr)
