"""Tests for mjx_parkour.checkpoint: bitwise round trip of named items, steps saved before items,
retention, and error messages."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import struct

from mjx_parkour import checkpoint


@struct.dataclass
class _State:
    params: dict
    opt_state: optax.OptState
    key: jax.Array  # typed key
    raw_key: jax.Array  # [2] uint32
    done: jax.Array  # [3] bool
    env_steps: jax.Array  # [] int32
    host_counts: np.ndarray  # [2] int64, numpy on host
    iteration: int


def _make_state(seed: int, hidden: int = 4) -> _State:
    key = jax.random.key(seed)
    key_w, key_state = jax.random.split(key)
    params = {"actor": {"kernel": jax.random.normal(key_w, (3, hidden)), "bias": jnp.zeros(hidden)}}
    return _State(
        params=params,
        opt_state=optax.adam(1e-3).init(params),
        key=jax.random.split(key_state, 2),
        raw_key=jax.random.PRNGKey(seed + 100),
        done=jnp.array([True, False, seed % 2 == 0]),
        env_steps=jnp.int32(1000 + seed),
        host_counts=np.array([seed, 7]),
        iteration=seed,
    )


ITEM = checkpoint.TRAINING_ITEM


def _save(run_dir, step, state, config=None, **kwargs):
    return checkpoint.save(run_dir, step, {ITEM: state}, config, **kwargs)


def _restore(run_dir, target, step=None, **kwargs):
    step, items = checkpoint.restore(run_dir, {ITEM: target}, step, **kwargs)
    return step, items[ITEM]


def _assert_bitwise_equal(a: _State, b: _State) -> None:
    assert jax.tree.structure(a) == jax.tree.structure(b)
    a = a.replace(key=jax.random.key_data(a.key))
    b = b.replace(key=jax.random.key_data(b.key))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


def test_roundtrip_is_bitwise_and_keeps_types(tmp_path: Path):
    state = _make_state(seed=1)
    config = {"network": {"hidden": [4]}, "ppo": {"learning_rate": 1e-4}, "seed": 1}
    path = _save(tmp_path, 10, state, config)
    assert path == tmp_path / "checkpoints" / "10" and path.is_dir()
    assert json.loads((tmp_path / "config.json").read_text()) == config
    assert checkpoint.read_config(tmp_path) == config
    assert checkpoint.read_config(tmp_path, step=10) == config

    step, restored = _restore(tmp_path, _make_state(seed=2))
    assert step == 10
    _assert_bitwise_equal(restored, state)
    assert jax.dtypes.issubdtype(restored.key.dtype, jax.dtypes.prng_key)
    assert isinstance(restored.host_counts, np.ndarray) and type(restored.iteration) is int
    # Same random stream after restore, which is what resuming needs.
    assert jnp.array_equal(jax.random.uniform(restored.key[0]), jax.random.uniform(state.key[0]))

    # Abstract targets from eval_shape work too (typed-key structs included).
    abstract = jax.eval_shape(lambda: _make_state(seed=3))
    abstract = abstract.replace(host_counts=np.zeros(2, np.int64), iteration=0)
    _, restored_abstract = _restore(tmp_path, abstract, step=10)
    _assert_bitwise_equal(restored_abstract, state)


def test_partial_restore_reads_a_subtree_and_still_checks_it(tmp_path: Path):
    state = _make_state(seed=1)
    _save(tmp_path, 3, state, None)
    only_params = _make_state(seed=2).replace(
        opt_state=None, key=None, raw_key=None, done=None, env_steps=None, host_counts=None
    )
    with pytest.raises(ValueError, match="leaves in the checkpoint but not in the target"):
        _restore(tmp_path, only_params)
    _, restored = _restore(tmp_path, only_params, partial=True)
    for a, b in zip(jax.tree.leaves(restored.params), jax.tree.leaves(state.params), strict=True):
        np.testing.assert_array_equal(a, b)
    assert restored.iteration == state.iteration and restored.opt_state is None
    with pytest.raises(ValueError, match="'params.actor.kernel' is \\(3, 4\\) float32"):
        _restore(tmp_path, _make_state(seed=2, hidden=8), partial=True)


def test_items_are_saved_together_and_read_apart(tmp_path: Path):
    state = _make_state(seed=1)
    rest = state.replace(params=None)
    checkpoint.save(tmp_path, 4, {"policy": state.params, "training": rest}, {"seed": 1})
    assert checkpoint.held_items(tmp_path, 4) == ["policy", "training"]
    assert checkpoint.verify(tmp_path, 4) is None
    # A reader of the policy gets it alone; the training item is not asked for.
    step, items = checkpoint.restore(tmp_path, {"policy": _make_state(seed=2).params})
    assert step == 4 and list(items) == ["policy"]
    for a, b in zip(jax.tree.leaves(items["policy"]), jax.tree.leaves(state.params), strict=True):
        np.testing.assert_array_equal(a, b)
    other = _make_state(seed=3)
    _, both = checkpoint.restore(
        tmp_path, {"policy": other.params, "training": other.replace(params=None)}
    )
    _assert_bitwise_equal(both["training"].replace(params=both["policy"]), state)
    with pytest.raises(ValueError, match="item 'policy' of checkpoint step 4 .*'actor.kernel'"):
        checkpoint.restore(tmp_path, {"policy": _make_state(seed=1, hidden=8).params})


def test_a_missing_item_or_a_bad_item_name_is_one_clear_error(tmp_path: Path):
    state = _make_state(seed=1)
    checkpoint.save(tmp_path, 1, {"policy": state.params}, None)  # as mjx_parkour.export writes
    with pytest.raises(
        ValueError, match=r"has no 'training' item \(it holds: policy\); a policy-only export"
    ):
        checkpoint.restore(tmp_path, {"policy": state.params, "training": state})
    for items, message in [
        ({"config": state}, "bad checkpoint item name 'config'"),
        ({"Policy": state}, "bad checkpoint item name 'Policy'"),
        ({}, "items must be a non-empty mapping"),
        ({"policy": {"w": jnp.zeros(0)}}, "checkpoint item 'policy' has no array to store"),
    ]:
        with pytest.raises(ValueError, match=message):
            checkpoint.save(tmp_path, 2, items, None)
    assert checkpoint.all_steps(tmp_path) == [1]


def test_a_step_saved_before_items_reads_through_its_prefixes(tmp_path: Path):
    """Today's save of one LEGACY_ITEM writes what earlier versions wrote for the whole state:
    the same item name, leaf names and files. Readers that give each item's prefix read it."""
    state = _make_state(seed=1)
    checkpoint.save(tmp_path, 3, {checkpoint.LEGACY_ITEM: state}, None)
    legacy = {"policy": "params.", "training": ""}
    other = _make_state(seed=2)
    _, items = checkpoint.restore(tmp_path, {"policy": other.params}, legacy=legacy)
    for a, b in zip(jax.tree.leaves(items["policy"]), jax.tree.leaves(state.params), strict=True):
        np.testing.assert_array_equal(a, b)
    targets = {"policy": other.params, "training": other.replace(params=None)}
    _, both = checkpoint.restore(tmp_path, targets, legacy=legacy)
    _assert_bitwise_equal(both["training"].replace(params=both["policy"]), state)
    # Both items asked for: a leaf the old state lacks is still an error, and so is no prefix.
    extra = {**targets, "training": {**targets["training"].__dict__, "extra": jnp.zeros(1)}}
    with pytest.raises(ValueError, match="leaves missing from the checkpoint: extra"):
        checkpoint.restore(tmp_path, extra, legacy=legacy)
    with pytest.raises(ValueError, match="has no 'policy' item .*saved before checkpoints had"):
        checkpoint.restore(tmp_path, {"policy": other.params})


def test_keep_last_n_latest_step_and_no_overwrite(tmp_path: Path):
    states = {s: _make_state(seed=s) for s in (1, 2, 3)}
    with checkpoint.Checkpointer(tmp_path, keep=2, async_save=True) as ckpt:
        for s, st in states.items():
            ckpt.save(s * 100, {ITEM: st}, {"seed": s})
        ckpt.wait_until_finished()
        assert ckpt.all_steps() == [200, 300]
        with pytest.raises(ValueError, match="step 300 already exists .* refusing to overwrite"):
            ckpt.save(300, {ITEM: states[1]})
        with pytest.raises(ValueError, match="before the latest checkpoint 300"):
            ckpt.save(250, {ITEM: states[1]})
    assert checkpoint.all_steps(tmp_path) == [200, 300]
    assert checkpoint.latest_step(tmp_path) == 300
    _, restored = _restore(tmp_path, states[1])
    _assert_bitwise_equal(restored, states[3])
    _, restored = _restore(tmp_path, states[1], step=200)
    _assert_bitwise_equal(restored, states[2])
    assert checkpoint.latest_step(tmp_path / "nothing_here") is None
    # A later synchronous save, from a new manager, applies the same retention.
    _save(tmp_path, 400, states[1], None, keep=2)
    assert checkpoint.all_steps(tmp_path) == [300, 400]


def test_errors_are_clear_and_leave_checkpoints_intact(tmp_path: Path):
    state = _make_state(seed=1)
    run = tmp_path / "run"
    _save(run, 5, state, {"hidden": 4})
    _save(run, 6, state, None)
    before = sorted(p.name for p in (run / "checkpoints").iterdir())

    with pytest.raises(FileNotFoundError, match="run directory .*missing.* does not exist"):
        _restore(tmp_path / "missing", state)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no checkpoints in .*empty"):
        _restore(tmp_path / "empty", state)
    with pytest.raises(ValueError, match="no checkpoint step 7 .* available steps: 5, 6"):
        _restore(run, state, step=7)
    with pytest.raises(ValueError) as e:
        _restore(run, _make_state(seed=1, hidden=8))
    msg = str(e.value)
    assert "checkpoint step 6" in msg and "does not match the target state" in msg
    assert "'params.actor.kernel' is (3, 4) float32 in the checkpoint but (3, 8) float32" in msg
    with pytest.raises(ValueError, match="leaves missing from the checkpoint: extra"):
        _restore(run, {**state.__dict__, "extra": jnp.zeros(1)})
    with pytest.raises(ValueError, match="'env_steps' is \\(\\) int32 in the checkpoint but"):
        _restore(run, state.replace(env_steps=jnp.float32(0)))
    with pytest.raises(FileNotFoundError, match="has no stored config"):
        checkpoint.read_config(run, step=6)

    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == before
    _, restored = _restore(run, _make_state(seed=9), step=5)
    _assert_bitwise_equal(restored, state)


def _run_python(script: str, run_dir: Path, **env: str) -> None:
    """Runs ``script`` with argv[1] = run_dir in a fresh interpreter from the repo root."""
    result = subprocess.run(
        [sys.executable, "-c", script, str(run_dir)],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
        env={**os.environ, **env},
    )
    assert result.returncode == 0, result.stderr


def test_save_survives_process_exit_without_close(tmp_path: Path):
    script = (
        "import sys, jax.numpy as jnp\n"
        "from mjx_parkour import checkpoint\n"
        "ckpt = checkpoint.Checkpointer(sys.argv[1], keep=3)\n"
        "w = jnp.arange(200_000, dtype=jnp.float32)\n"
        "ckpt.save(7, {'training': {'w': w}}, {'seed': 0})\n"
        "raise SystemExit(0)\n"
    )
    _run_python(script, tmp_path)
    assert checkpoint.all_steps(tmp_path) == [7]
    _, restored = _restore(tmp_path, {"w": jnp.zeros(200_000, jnp.float32)})
    assert jnp.array_equal(restored["w"], jnp.arange(200_000, dtype=jnp.float32))


def test_checkpoint_of_another_topology_restores_into_abstract_target(tmp_path: Path):
    """A checkpoint saved on other devices (here: two host devices, env axis sharded; in use:
    a GPU run exported and evaluated on a CPU) restores into a sharding-free eval_shape target."""
    script = (
        "import sys, jax, jax.numpy as jnp, numpy as np\n"
        "from jax.sharding import Mesh, NamedSharding, PartitionSpec\n"
        "from mjx_parkour import checkpoint\n"
        "assert jax.device_count() == 2\n"
        "mesh = Mesh(np.array(jax.devices()), ('envs',))\n"
        "w = jax.device_put(jnp.arange(8.0), NamedSharding(mesh, PartitionSpec('envs')))\n"
        "checkpoint.save(sys.argv[1], 3, {'training': {'w': w, 'b': jnp.ones(3)}}, {'seed': 0})\n"
    )
    _run_python(script, tmp_path, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    target = {
        "w": jax.ShapeDtypeStruct((8,), jnp.float32),
        "b": jax.ShapeDtypeStruct((3,), jnp.float32),
    }
    step, restored = _restore(tmp_path, target)
    assert step == 3 and restored["w"].devices() == {jax.devices()[0]}
    np.testing.assert_array_equal(restored["w"], np.arange(8.0))
    np.testing.assert_array_equal(restored["b"], np.ones(3))


def _damage(step_dir: Path, how: str) -> None:
    # The arrays' bytes: OCDBT data files (orbax reads the merged copy in <item>/d, not always
    # the per-process one), each damaged.
    arrays = [p for p in (step_dir / ITEM).rglob("*") if p.is_file() and p.parent.name == "d"]
    largest = max(arrays, key=lambda p: p.stat().st_size)
    if how in ("truncate", "legacy_truncate"):
        for p in arrays:
            p.write_bytes(p.read_bytes()[:10])
    elif how == "delete":
        for p in arrays:
            p.unlink()
    elif how == "no_metadata":
        (step_dir / ITEM / "_METADATA").unlink()
    elif how == "flip":
        data = bytearray(largest.read_bytes())
        data[len(data) // 2] ^= 0xFF
        largest.write_bytes(bytes(data))
    if how.startswith("legacy"):  # saved before manifests: only reading the arrays finds it
        (step_dir / checkpoint.MANIFEST_FILE).unlink()


@pytest.mark.parametrize("how", ["truncate", "delete", "no_metadata", "flip", "legacy_truncate"])
def test_a_damaged_latest_step_is_named_and_the_previous_one_used(tmp_path, how, caplog):
    old, new = _make_state(seed=1), _make_state(seed=2)
    _save(tmp_path, 1, old, {"seed": 1})
    _save(tmp_path, 2, new, {"seed": 2})
    step_dir = tmp_path / "checkpoints" / "2"
    _damage(step_dir, how)

    with caplog.at_level("WARNING", logger="mjx_parkour.checkpoint"):
        step, restored = _restore(tmp_path, _make_state(seed=3))
    assert step == 1
    _assert_bitwise_equal(restored, old)
    assert f"skipping damaged checkpoint {step_dir}" in caplog.text
    with pytest.raises(checkpoint.CorruptCheckpointError, match=r"step 2 .*complete steps: 1\)"):
        _restore(tmp_path, _make_state(seed=3), step=2)
    if how != "legacy_truncate":  # found without reading the arrays
        assert checkpoint.verify(tmp_path, 2).startswith(str(step_dir))
        assert checkpoint.select_step(tmp_path) == 1 and checkpoint.complete_steps(tmp_path) == [1]
    assert checkpoint.all_steps(tmp_path) == [1, 2]  # reported, not deleted


def test_no_complete_step_is_one_clear_error(tmp_path):
    _save(tmp_path, 1, _make_state(seed=1), None)
    _damage(tmp_path / "checkpoints" / "1", "no_metadata")
    with pytest.raises(
        checkpoint.CorruptCheckpointError, match="no complete checkpoint in .*_METADATA"
    ):
        _restore(tmp_path, _make_state(seed=1))


def test_a_failed_save_leaves_no_temporary_step_and_keeps_the_others(tmp_path, monkeypatch):
    """A full disk surfaces in orbax's finalize (here: made to raise ENOSPC there)."""
    import errno

    from orbax.checkpoint._src.path import atomicity

    state = _make_state(seed=1)
    _save(tmp_path, 1, state, None)

    async def disk_full(self):
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(atomicity.AtomicRenameTemporaryPath, "finalize", disk_full)
        with pytest.raises(checkpoint.CheckpointWriteError) as e:
            _save(tmp_path, 2, state, None)
    assert "\n" not in str(e.value) and "checkpoint 2" in str(e.value)
    assert "No space left on device" in str(e.value)
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["1"]
    _save(tmp_path, 2, state, None)  # once there is room again
    assert checkpoint.complete_steps(tmp_path) == [1, 2]


def test_a_kill_during_cleanup_of_old_steps_leaves_no_half_deleted_step(tmp_path: Path):
    """SIGKILL after the first file of the old step is deleted: it is no step any more, and the
    next Checkpointer removes what is left of it."""
    script = (
        "import os, shutil, signal, sys, jax.numpy as jnp\n"
        "from mjx_parkour import checkpoint\n"
        "state = {'w': jnp.arange(1000.0), 'b': jnp.ones(3)}\n"
        "checkpoint.save(sys.argv[1], 1, {'training': state}, None, keep=1)\n"
        "real_rmtree = shutil.rmtree\n"
        "def killed_midway(path, *args, **kwargs):\n"
        "    next(p for p in __import__('pathlib').Path(path).rglob('*') if p.is_file()).unlink()\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
        "shutil.rmtree = killed_midway\n"
        "checkpoint.save(sys.argv[1], 2, {'training': state}, None, keep=1)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert result.returncode == -9, result.stderr[-2000:]
    assert checkpoint.all_steps(tmp_path) == [2] and checkpoint.complete_steps(tmp_path) == [2]
    assert checkpoint.select_step(tmp_path) == 2
    with checkpoint.Checkpointer(tmp_path, keep=1):
        pass
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["2"]
