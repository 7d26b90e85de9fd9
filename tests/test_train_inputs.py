"""Inputs the trainer refuses before it builds its carry (the compiles, the slow part of a start):
each with one clear line and exit status 2, and nothing on disk changed. Nothing is compiled here:
the free-space check builds the env (no compile) for the shapes of the run's checkpoints."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import parkour_env
from mjx_parkour import checkpoint, config, leaf_tree
from mjx_parkour.train import train, train_step

REPO = Path(__file__).resolve().parents[1]
TINY = ["config=smoke", "env.num_envs=8", "unroll_length=8", "iterations_per_chunk=2"]
TINY += ["num_iterations=4", "checkpoint_every=2"]


class CarryBuilt(Exception):
    """The trainer got past its checks: it began to build (compile) the carry."""


@pytest.fixture(autouse=True)
def no_carry(monkeypatch):
    real = train_step.init_carry

    def built(env, networks, cfg):
        if not isinstance(jnp.zeros(()), jax.core.Tracer):  # eval_shape's trace is the size
            raise CarryBuilt
        return real(env, networks, cfg)

    monkeypatch.setattr(train, "init_carry", built)


def _run_with_checkpoint(run_dir: Path, step: int, **overrides) -> config.TrainConfig:
    """A run directory with config.json and a (stand-in state) checkpoint at ``step``."""
    cfg, _ = config.load([*TINY, *(f"{k}={v}" for k, v in overrides.items())])
    checkpoint.save(run_dir, step, {checkpoint.TRAINING_ITEM: {"w": jnp.ones(3)}}, cfg)
    return cfg


def _main(argv, capsys) -> tuple[int, str]:
    """train.main's exit status and its error line; there must be one and no traceback."""
    code = train.main(argv)
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in err, err
    return code, errors[0]


def test_an_unwritable_run_dir_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    code, err = _main([*TINY, f"run_dir={tmp_path / 'file' / 'run'}"], capsys)
    assert code == 2 and err.startswith("error: run directory") and "is not writable" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_read_only_run_dir_is_one_line(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    run_dir.chmod(0o555)
    try:
        code, err = _main([*TINY, f"run_dir={run_dir}"], capsys)
    finally:
        run_dir.chmod(0o755)
    assert code == 2 and "is not writable: Permission denied" in err


def _free(monkeypatch, mib: float) -> None:
    real = train.shutil.disk_usage
    monkeypatch.setattr(
        train.shutil, "disk_usage", lambda path: real(path)._replace(free=int(mib * 2**20))
    )


def test_the_free_space_check_wants_two_of_this_runs_checkpoints(tmp_path, capsys, monkeypatch):
    """config=smoke's checkpoints are about 2.5 MiB (not a fixed 32 MiB agent's): 20 MiB free is
    room for two; 4 MiB is not, and the run directory it made is removed."""
    _free(monkeypatch, 20)
    with pytest.raises(CarryBuilt):
        train.main(["config=smoke", f"run_dir={tmp_path / 'fits'}"])
    _free(monkeypatch, 4)
    code, err = _main(["config=smoke", f"run_dir={tmp_path / 'runs' / 'full'}"], capsys)
    assert code == 2 and "not enough free space for run directory" in err
    assert "4 MiB free, its checkpoints need about 5 MiB (two of them)" in err
    assert [p.name for p in tmp_path.iterdir()] == ["fits", "runs"]
    assert not any((tmp_path / "runs").iterdir())  # the refused run left nothing


def _noise(shape: jax.ShapeDtypeStruct, rng: np.random.Generator):
    """Random values of that shape (a trained state's do not compress away as zeros would)."""
    if jax.dtypes.issubdtype(shape.dtype, jax.dtypes.prng_key):
        return jax.random.wrap_key_data(rng.integers(0, 2**32, (*shape.shape, 2), np.uint32))
    if jnp.issubdtype(shape.dtype, jnp.floating):
        return rng.standard_normal(shape.shape).astype(shape.dtype)
    return rng.integers(0, 2, shape.shape).astype(shape.dtype)


def test_the_checkpoint_size_estimate_is_a_saved_checkpoints(tmp_path):
    """The preflight's size, the carry's bytes from jax.eval_shape (nothing compiled), against
    the bytes on disk of a checkpoint of that carry, for one seed and for two."""
    rng = np.random.default_rng(0)
    for seeds in (1, 2):
        cfg, _ = config.load([*TINY, f"num_seeds={seeds}"])
        env, networks = parkour_env.ParkourEnv(cfg.env), train_step.make_networks(cfg)
        shapes = jax.eval_shape(lambda: train_step.init_carry(env, networks, cfg))  # noqa: B023
        estimate = leaf_tree.nbytes(shapes)
        run_dir = tmp_path / f"seeds{seeds}"
        carry = jax.tree.map(lambda x: _noise(x, rng), shapes)
        checkpoint.save(run_dir, 2, train.checkpoint_items(carry), cfg)
        on_disk = checkpoint.directory_bytes(run_dir / checkpoint.CHECKPOINT_DIR / "2")
        assert 0.8 * on_disk < estimate < 1.25 * on_disk, (seeds, estimate, on_disk)


def test_resume_at_or_past_num_iterations_says_so(tmp_path, capsys):
    _run_with_checkpoint(tmp_path, 4)
    for n in (4, 2):
        code, err = _main([f"resume={tmp_path}", f"num_iterations={n}"], capsys)
        assert code == 2 and f"already at iteration 4 of num_iterations={n}: nothing" in err
    assert checkpoint.complete_steps(tmp_path) == [4]


def test_resume_refuses_settings_that_make_the_saved_state_meaningless(tmp_path, capsys):
    _run_with_checkpoint(tmp_path, 2)
    for item, message in [
        ("seed=7", "seed cannot change on resume (1 -> 7): the saved state holds"),
        ("env.num_envs=16", "env.num_envs cannot change on resume (8 -> 16)"),
    ]:
        code, err = _main([f"resume={tmp_path}", item], capsys)
        assert code == 2 and message in err, err


def test_resume_with_a_malformed_metrics_line_names_it(tmp_path, capsys):
    _run_with_checkpoint(tmp_path, 2)
    rows = '{"iteration": 1, "step": 64}\n{"iteration": 2,, "step": 128}\n{"iteration": 3}\n'
    (tmp_path / "metrics.jsonl").write_text(rows)
    code, err = _main([f"resume={tmp_path}"], capsys)
    assert code == 2 and "metrics.jsonl:2: not a JSON object" in err
    assert "fix or delete that line" in err
    assert (tmp_path / "metrics.jsonl").read_text() == rows  # nothing rewritten


def test_resume_of_a_missing_directory_names_it(tmp_path, capsys):
    code, err = _main([f"resume={tmp_path / 'missing'}"], capsys)
    assert code == 2 and "resume directory" in err and "missing' does not exist" in err
    assert "config.json" not in err


def test_resume_with_only_damaged_checkpoints_names_them(tmp_path, capsys):
    _run_with_checkpoint(tmp_path, 2)
    (tmp_path / "checkpoints" / "2" / checkpoint.TRAINING_ITEM / "_METADATA").unlink()
    code, err = _main([f"resume={tmp_path}"], capsys)
    assert code == 2 and "no complete checkpoint in" in err and "_METADATA is missing" in err
    code, err = _main([f"resume={tmp_path}", "resume_step=2"], capsys)
    assert code == 2 and "checkpoint step 2 is incomplete or damaged" in err


def test_a_config_file_that_raises_is_named(tmp_path, capsys):
    path = tmp_path / "broken.py"
    path.write_text("def get_config():\n    raise ValueError('unroll_length must be > 0')\n")
    code, err = _main([f"config={path}"], capsys)
    assert code == 2
    assert f"config file {str(path)!r}, line 2: get_config() raised ValueError: unroll" in err


def test_cli_imports_keep_stdout_clean():
    """MJX prints "Failed to import warp" on stdout; the CLIs' stdout carries their results."""
    modules = ("train.train", "evaluate.evaluate", "render", "export")
    code = "import " + ", ".join(f"mjx_parkour.{m}" for m in modules)
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout == "" and "warp" not in out.stderr
