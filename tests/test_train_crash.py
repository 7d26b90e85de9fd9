"""Crash injection: `python -m mjx_parkour.train` killed with SIGKILL around its saves, resumed
each time, ends with the metrics rows and the final checkpoint of an uninterrupted run.

Each process imports, builds the env and traces; the chunk is compiled once a session through
the compilation cache of tests/conftest.py: the tiny config of tests/test_train.py, whose
fixture has compiled the same program by the time this file runs.
"""

import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from envs import parkour_env
from mjx_parkour import checkpoint, config, leaf_tree
from mjx_parkour.train import train, train_step
from tests import tiny_run

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]
ARGV = [*tiny_run.ARGV, "num_iterations=8", "keep_checkpoints=1"]

# Runs train.main after arranging a SIGKILL of this process at one point of one save.
DRIVER = """
import os, shutil, signal, sys
from pathlib import Path
from orbax.checkpoint._src.path import atomicity
from mjx_parkour import checkpoint
from mjx_parkour.train import train

point, step = sys.argv[1], sys.argv[2]
die = lambda: os.kill(os.getpid(), signal.SIGKILL)
if point == "before_save":  # the metrics row is written, the save not begun
    real_save = checkpoint.Checkpointer.save
    def save(self, s, *args, **kwargs):
        if str(s) == step:
            die()
        return real_save(self, s, *args, **kwargs)
    checkpoint.Checkpointer.save = save
elif point in ("during_save", "after_finalize"):  # orbax's tmp dir written / renamed
    real_finalize = atomicity.AtomicRenameTemporaryPath.finalize
    async def finalize(self):
        if point == "during_save" and self.get_final().name == step:
            die()
        await real_finalize(self)
        if self.get_final().name == step:
            die()  # before the manifest and the removal of older steps
    atomicity.AtomicRenameTemporaryPath.finalize = finalize
elif point == "during_cleanup":  # one file of an old step deleted
    real_rmtree = shutil.rmtree
    def rmtree(path, *args, **kwargs):
        if Path(path).name.startswith(checkpoint.TRASH_PREFIX):
            next(p for p in Path(path).rglob("*") if p.is_file()).unlink()
            die()
        return real_rmtree(path, *args, **kwargs)
    shutil.rmtree = rmtree
sys.exit(train.main(sys.argv[3:]))
"""


def _train(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", DRIVER, *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(process: subprocess.Popen) -> tuple[int, str]:
    _, err = process.communicate(timeout=900)
    return process.returncode, err


def _restored(run_dir: Path, target) -> dict[str, np.ndarray]:
    step, carry = train.restore_carry(run_dir, target)
    assert step == 8
    return {k: np.asarray(v) for k, v in leaf_tree.to_storable(carry).items()}


def test_sigkill_around_saves_then_resume_equals_an_uninterrupted_run(tmp_path):
    run, reference = tmp_path / "run", tmp_path / "reference"
    uninterrupted = _train("none", "0", *ARGV, f"run_dir={reference}")  # alongside the chain
    resume = [f"resume={run}"]
    chain = [
        # (kill point, step, argv, what is on disk afterwards)
        ("before_save", "4", [*ARGV, f"run_dir={run}"]),  # checkpoint 2, rows 2 4
        ("during_save", "4", resume),  # checkpoint 2 + an orbax tmp dir of 4, rows 2 4
        ("after_finalize", "4", resume),  # checkpoints 2 4 (4 without manifest), rows 2 4
        ("during_cleanup", "6", resume),  # checkpoints 4 6, half of 2 as .deleting-2
    ]
    for point, step, argv in chain:
        code, err = _finish(_train(point, step, *argv))
        assert code == -9, f"{point}: exit {code}\n{err[-3000:]}"
        assert "Traceback" not in err, err[-3000:]
    assert checkpoint.complete_steps(run) == [4, 6]
    for process in (_train("none", "0", *resume), uninterrupted):
        code, err = _finish(process)
        assert code == 0, err[-3000:]

    rows, expected = tiny_run.rows_without_timings(run), tiny_run.rows_without_timings(reference)
    assert [r["iteration"] for r in rows] == [2, 4, 6, 8]
    assert rows == expected  # bitwise: json floats round-trip exactly
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["8"]
    assert not (run / "set_aside").exists()
    cfg = config.load(ARGV)[0]
    env = parkour_env.ParkourEnv(cfg.env)
    target = jax.eval_shape(lambda: train_step.init_carry(env, train_step.make_networks(cfg), cfg))
    got, want = _restored(run, target), _restored(reference, target)
    assert got.keys() == want.keys()
    for name, value in got.items():
        assert value.dtype == want[name].dtype and value.tobytes() == want[name].tobytes(), name
    assert json.loads((run / "config.json").read_text()) == json.loads(
        (reference / "config.json").read_text()
    )
