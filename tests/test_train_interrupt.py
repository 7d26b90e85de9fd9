"""Ctrl-C while `python -m mjx_parkour.train` compiles: exit 130, one line, no crash.

jaxlib's compile polls for signals, so a Ctrl-C raises KeyboardInterrupt out of it while XLA
goes on compiling on its own thread; a process that then tore the interpreter down under that
thread died with SIGSEGV in 4 of 5 tries (issue 41). Each try here sends real SIGINTs one second
into a compile, through a hook on jax's compile call, so every try lands in the race.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mjx_parkour import checkpoint
from tests import tiny_run

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]

# Runs `python -m mjx_parkour.train` after arranging SIGINTs one second into the first compile
# that lasts that long: at the start (before the loop), or of the loop's first chunk.
DRIVER = """
import os, runpy, signal, sys, threading, time
from jax._src import compiler
from mjx_parkour.train import train

where, count = sys.argv[1], int(sys.argv[2])
state = {"armed": where == "start", "sent": False}
real_compile, real_loop = compiler.backend_compile_and_load, train.run_loop

def compile_and_load(*args, **kwargs):
    done = threading.Event()
    def interrupt():
        if not done.wait(1.0) and state["armed"] and not state["sent"]:
            for _ in range(count):
                os.kill(os.getpid(), signal.SIGINT)
                state["sent"] = True
                time.sleep(0.3)
    threading.Thread(target=interrupt, daemon=True).start()
    try:
        return real_compile(*args, **kwargs)
    finally:
        done.set()

def run_loop(*args, **kwargs):
    if where == "start" and not state["sent"]:
        sys.exit("no compile of the start lasted a second")
    state["armed"] = True
    return real_loop(*args, **kwargs)

compiler.backend_compile_and_load = compile_and_load
train.run_loop = run_loop
sys.argv = ["mjx_parkour.train", *sys.argv[3:]]
runpy.run_module("mjx_parkour.train", run_name="__main__")
"""


@pytest.mark.parametrize(
    "where, count, tries",
    [
        ("start", 1, 3),  # one Ctrl-C stops at once before the loop (nothing to save)
        ("chunk", 2, 2),  # the first asks to stop after the chunk, the second stops now
    ],
)
def test_ctrl_c_while_compiling_exits_130_with_one_line_and_no_crash(tmp_path, where, count, tries):
    # The compiles must really run, not come from the cache that earlier tests filled.
    env = dict(os.environ, PYTHONFAULTHANDLER="1", JAX_ENABLE_COMPILATION_CACHE="false")
    for i in range(tries):
        run_dir = tmp_path / f"run{i}"
        argv = [*tiny_run.ARGV, f"run_dir={run_dir}"]
        out = subprocess.run(
            [sys.executable, "-c", DRIVER, where, str(count), *argv],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        err = out.stderr
        assert out.returncode == 130, f"try {i}: exit {out.returncode}\n{err[-3000:]}"
        assert "Fatal Python error" not in err and "Traceback" not in err, err[-3000:]
        message = f"interrupted before any checkpoint was saved in {run_dir}; nothing to continue"
        assert err.splitlines()[-1] == message, err[-3000:]
        assert checkpoint.complete_steps(run_dir) == []
