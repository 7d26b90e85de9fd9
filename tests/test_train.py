"""The scanned trainer on a tiny config: finite losses, compile-once, DR switch, exact resume,
the divergence guard, resume and interrupt handling, and crash injection around saves."""

import contextlib
import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import parkour_env
from mjx_parkour import checkpoint, config, leaf_tree
from mjx_parkour.config import configlib
from mjx_parkour.train import loop, metrics, stats, train, train_step
from tests import tiny_run

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]


def tiny_config() -> config.TrainConfig:
    return config.load(tiny_run.ARGV)[0]


@pytest.fixture(scope="module")
def tiny_env():
    return parkour_env.ParkourEnv(tiny_config().env)


@pytest.fixture(scope="module")
def trainer(tiny_env):
    cfg = tiny_config()
    env = tiny_env
    networks = train_step.make_networks(cfg)
    chunk = train_step.make_train_chunk(env, networks, cfg)
    fresh = lambda seed=cfg.seed: jax.device_put(  # noqa: E731
        train_step.init_carry(env, networks, dataclasses.replace(cfg, seed=seed)), jax.devices()[0]
    )
    return cfg, chunk, fresh


@dataclasses.dataclass
class StandIn:
    lengths: list  # the chunk lengths built, in order
    diverge_at: int | None = None  # this iteration's loss is NaN
    interrupt: bool = False  # Ctrl-C (a second one) inside the first chunk


@pytest.fixture
def stand_in(tiny_env, monkeypatch):
    """train.train with the module's env and, instead of the compiled chunk (another length or
    config would compile again), a stand-in that only advances the iteration: for the host
    loop."""
    stand_in = StandIn(lengths=[])

    def make_train_chunk(env, networks, cfg, sharding=None, length=None):
        length = cfg.iterations_per_chunk if length is None else length
        stand_in.lengths.append(length)

        def chunk(carry):
            if stand_in.interrupt:
                raise KeyboardInterrupt
            iterations = np.asarray(carry.iteration) + 1 + np.arange(length)
            finite = (iterations != stand_in.diverge_at).astype(np.float32)
            ones = np.ones(length)
            chunk_stats = stats.Stats(
                means={
                    "loss/value_loss": np.where(finite > 0, 1.0, np.nan),
                    train_step.FINITE_KEY: finite,
                },
                counts={"env/nan_resets": ones},
                latest={"env/terrain_level": ones},
                episodes=stats.Episodes(count=ones, return_sum=ones, length_sum=ones),
            )
            return carry.replace(iteration=carry.iteration + length), chunk_stats

        return chunk

    monkeypatch.setattr(parkour_env, "ParkourEnv", lambda cfg: tiny_env)
    monkeypatch.setattr(train, "make_train_chunk", make_train_chunk)
    return stand_in


def _write_rows(run_dir: Path, iterations, batch_size: int) -> None:
    sink = metrics.JsonlSink(run_dir / "metrics.jsonl")
    for it in iterations:
        sink.write(it * batch_size, {"iteration": it})
    sink.close()


def _iterations(run_dir: Path) -> list[int]:
    return [r["iteration"] for r in metrics.read_jsonl(run_dir / "metrics.jsonl")]


def _save_run(run_dir: Path, carry, cfg: config.TrainConfig, step: int) -> None:
    """A run directory as train leaves it: config.json and a checkpoint at ``step``."""
    carry = jax.device_get(carry).replace(iteration=np.int32(step))
    checkpoint.save(run_dir, step, train.checkpoint_items(carry), configlib.to_dict(cfg))


def _metrics(m: stats.Stats) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in stats.named(m).items()}


def test_chunks_train_switch_dr_and_resume_exactly(trainer, tmp_path):
    cfg, chunk, fresh = trainer
    c0 = fresh()
    c1, s1 = chunk(c0)
    saved = jax.device_get(c1)  # the chunk donates its input; keep a host copy to save
    c2, m2 = chunk(c1)
    m1, m2 = _metrics(s1), _metrics(m2)
    assert chunk._cache_size() == 1, "the second chunk must not recompile"
    assert int(c2.iteration) == 4
    for k, v in {**m1, **m2}.items():
        assert np.all(np.isfinite(v)), k
    np.testing.assert_array_equal(m1[train_step.FINITE_KEY], [1, 1])
    assert loop.divergence(s1, first_iteration=1) is None
    # DR switches on at iteration 3, the second step of the second chunk, without a recompile.
    np.testing.assert_array_equal(m1["env/dr_on"], [0, 0])
    np.testing.assert_array_equal(m2["env/dr_on"], [0, 1])
    assert int(c2.agent.num_updates) == 4
    # Exact resume: restore iteration 2 into a carry built with another seed, run the same chunk.
    checkpoint.save(tmp_path, 2, train.checkpoint_items(saved), {"name": cfg.name})
    step, restored = train.restore_carry(tmp_path, fresh(seed=123))
    assert step == 2 and int(restored.iteration) == 2
    restored = jax.device_put(restored, jax.devices()[0])
    _, m2_resumed = chunk(restored)
    assert chunk._cache_size() == 1
    for k, v in _metrics(m2_resumed).items():
        np.testing.assert_array_equal(v, m2[k], err_msg=k)
    # A step saved with the env's metrics in it (as before they were left out), one of them no
    # longer logged, restores the same state.
    items = train.checkpoint_items(saved)
    metrics = {**saved.env_state.metrics, "env/retired_metric": np.zeros(cfg.env.num_envs)}
    items[checkpoint.TRAINING_ITEM] = items[checkpoint.TRAINING_ITEM].replace(
        env_state=saved.env_state.replace(metrics=metrics)
    )
    checkpoint.save(tmp_path / "older", 2, items, {"name": cfg.name})
    _, older = train.restore_carry(tmp_path / "older", fresh(seed=123))
    _, newer = train.restore_carry(tmp_path, fresh(seed=123))
    assert "env/retired_metric" not in older.env_state.metrics
    older, newer = (leaf_tree.to_storable(c) for c in (older, newer))
    assert older.keys() == newer.keys()
    for k, v in older.items():
        np.testing.assert_array_equal(np.asarray(v), np.asarray(newer[k]), err_msg=k)


def test_divergence_is_flagged_inside_the_compiled_step(trainer):
    """lr = 1e30 (a state leaf, so the same compiled chunk): the first update's losses are NaN."""
    _, chunk, fresh = trainer
    carry = fresh()
    lr = jax.device_put(jnp.float32(1e30), jax.devices()[0])  # committed, as the chunk's inputs
    _, m = chunk(carry.replace(agent=carry.agent.replace(learning_rate=lr)))
    assert np.asarray(m.means[train_step.FINITE_KEY])[0] == 0
    message = loop.divergence(m, first_iteration=5)
    assert message.startswith("training diverged at iteration 5: loss/")
    assert message.endswith((" is nan", " is inf", " is -inf"))


def test_resume_under_another_contact_budget_says_which_key(trainer, tmp_path):
    cfg, _, fresh = trainer
    _save_run(tmp_path, fresh(), cfg, 2)
    robot = dataclasses.replace(cfg.env.robot, max_contacts=0)
    other = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, robot=robot))
    with pytest.raises(ValueError, match="another env.robot.max_contacts than 0"):
        train.train(other, tmp_path, resume=True)
    assert checkpoint.all_steps(tmp_path) == [2]  # nothing saved was lost


def test_a_fresh_run_into_a_run_dir_with_checkpoints_is_refused(trainer, tmp_path):
    cfg, _, fresh = trainer
    _save_run(tmp_path, fresh(), cfg, 2)
    with pytest.raises(ValueError, match=f"continue it with resume={tmp_path}"):
        train.train(cfg, tmp_path)
    assert checkpoint.all_steps(tmp_path) == [2]  # nothing saved was lost


def test_resume_with_another_iterations_per_chunk_realigns_to_its_schedule(
    trainer, tmp_path, stand_in
):
    """Saved at iteration 4 with 2 a chunk, resumed with 5: one chunk of 1 first, then 5, rows
    and checkpoints at 5 and 10, and no iteration past num_iterations."""
    cfg, _, fresh = trainer
    _save_run(tmp_path, fresh(), cfg, 4)
    resumed = dataclasses.replace(
        cfg, iterations_per_chunk=5, num_iterations=10, checkpoint_every=5, keep_checkpoints=5
    )
    carry = train.train(resumed, tmp_path, resume=True)
    assert int(carry.iteration) == 10 and stand_in.lengths == [1, 5]
    assert _iterations(tmp_path) == [5, 10]
    assert checkpoint.all_steps(tmp_path) == [4, 5, 10]


def test_resume_with_another_batch_shape_keeps_rows_by_iteration(trainer, tmp_path, stand_in):
    """Iterations 1-4 logged, checkpoint at 2, resumed with half the unroll: rows 1-4 (by env
    steps at the new batch size it kept 1 only), env steps counted at each one's batch size."""
    cfg, _, fresh = trainer
    _save_run(tmp_path, fresh(), cfg, 2)
    _write_rows(tmp_path, (1, 2, 3, 4), cfg.batch_size)
    half = dataclasses.replace(cfg, unroll_length=4, iterations_per_chunk=1)
    train.train(half, tmp_path, resume=True)
    rows = metrics.read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    b, h = cfg.batch_size, half.batch_size
    assert [r["step"] for r in rows] == [b, 2 * b, 2 * b + h, 2 * b + 2 * h]


def test_a_damaged_latest_checkpoint_is_named_and_set_aside(trainer, tmp_path, stand_in, caplog):
    cfg, _, fresh = trainer
    for step in (2, 4):
        _save_run(tmp_path, fresh(), cfg, step)
    _write_rows(tmp_path, (2, 4), cfg.batch_size)
    damaged = tmp_path / "checkpoints" / "4"
    (damaged / checkpoint.TRAINING_ITEM / "_METADATA").unlink()
    with caplog.at_level("WARNING"):
        train.train(cfg, tmp_path, resume=True)
    assert f"skipping damaged checkpoint {damaged}" in caplog.text
    assert checkpoint.complete_steps(tmp_path) == [2, 4] and _iterations(tmp_path) == [2, 4]
    (aside,) = (tmp_path / "set_aside").iterdir()  # kept, not deleted
    assert (aside / "4" / checkpoint.TRAINING_ITEM).is_dir() and _iterations(aside) == [4]


def test_resume_reports_a_kept_checkpoint_whose_row_was_cut_off(
    trainer, tmp_path, stand_in, caplog
):
    """Rows 2 and a cut-off 4 (a crash mid-write), checkpoints 2 and 4: the resume from 4 says
    that 4 has no row (a gap in the curves nothing can fill) and keeps the cut text in the log."""
    cfg, _, fresh = trainer
    cfg = dataclasses.replace(cfg, num_iterations=6)
    for step in (2, 4):
        _save_run(tmp_path, fresh(), cfg, step)
    _write_rows(tmp_path, (2,), cfg.batch_size)
    cut = '{"step": 256, "wall_time": 1.5, "loss/value_loss": 0.2'
    with (tmp_path / "metrics.jsonl").open("a") as f:
        f.write(cut)
    with caplog.at_level("INFO"):
        train.train(cfg, tmp_path, resume=True)
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert warned == [
        f"{tmp_path / 'metrics.jsonl'} has no row for iteration 4, which the resume keeps as a "
        "checkpoint: the curves have a gap there (its last line was cut off mid-write; the "
        "line is in train.log)"
    ]
    assert any(cut in r.getMessage() for r in caplog.records if r.levelname == "INFO")
    assert _iterations(tmp_path) == [2, 6]


def test_resume_step_continues_from_an_earlier_checkpoint(trainer, tmp_path, stand_in):
    cfg, _, fresh = trainer
    for step in (2, 4):
        _save_run(tmp_path, fresh(), cfg, step)
    _write_rows(tmp_path, (2, 4), cfg.batch_size)
    assert train.main([f"resume={tmp_path}", "resume_step=x"]) == 2
    train.train(cfg, tmp_path, resume=True, resume_step=2)
    assert checkpoint.all_steps(tmp_path) == [2, 4] and _iterations(tmp_path) == [2, 4]
    (aside,) = (tmp_path / "set_aside").iterdir()
    assert (aside / "4").is_dir() and _iterations(aside) == [4]
    with pytest.raises(ValueError, match="no checkpoint step 3 .* available steps: 2, 4"):
        train.train(cfg, tmp_path, resume=True, resume_step=3)


def test_divergence_stops_the_run_and_keeps_the_last_finite_checkpoint(
    trainer, tmp_path, stand_in, capsys
):
    stand_in.diverge_at = 3
    run_dir = tmp_path / "run"
    assert train.main([*tiny_run.ARGV, f"run_dir={run_dir}"]) == 3
    err = capsys.readouterr().err
    assert "error: training diverged at iteration 3: loss/value_loss is nan" in err
    assert f"continue from it with resume={run_dir}" in err
    assert checkpoint.complete_steps(run_dir) == [2]
    # No row without its checkpoint for plots and resumes to trip on: the log keeps it.
    assert _iterations(run_dir) == [2]
    (diverged,) = [
        line for line in (run_dir / "train.log").read_text().splitlines() if "NaN" in line
    ]
    assert "the diverged chunk's rows, left out of the metrics:" in diverged
    assert '"iteration": 4' in diverged and '"loss/value_loss": NaN' in diverged
    assert "NaN" not in err and "the diverged chunk's rows" not in err


def test_a_full_disk_during_a_save_is_one_line_and_keeps_the_earlier_checkpoint(
    tmp_path, stand_in, capsys, monkeypatch
):
    """ENOSPC in orbax's finalize of checkpoint 4 (its noise goes to train.log only)."""
    import errno

    from orbax.checkpoint._src.path import atomicity

    real_finalize = atomicity.AtomicRenameTemporaryPath.finalize

    async def finalize(self):
        if self.get_final().name == "4":
            raise OSError(errno.ENOSPC, "No space left on device")
        await real_finalize(self)

    monkeypatch.setattr(atomicity.AtomicRenameTemporaryPath, "finalize", finalize)
    run_dir = tmp_path / "run"
    assert train.main([*tiny_run.ARGV, f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-2].startswith("error: could not write checkpoint 4 to")
    assert err[-2].endswith("No space left on device")
    assert err[-1] == f"stopped; continue with resume={run_dir} (from iteration 2)"
    assert not any("Traceback" in line or "orbax" in line for line in err)
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["2"]
    assert "Traceback" in (run_dir / "train.log").read_text()  # the details, for a bug report


def test_a_full_disk_for_a_metrics_row_names_the_file_and_how_to_continue(
    tmp_path, stand_in, capsys, monkeypatch
):
    """The OS's own ENOSPC (iteration 4's row goes to /dev/full) after checkpoint 2: one line
    naming metrics.jsonl, then how to continue; rows and checkpoints saved before it stay."""
    tiny_run.full_disk_from(monkeypatch, 4)
    run_dir = tmp_path / "run"
    assert train.main([*tiny_run.ARGV, f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err.splitlines()
    path = run_dir / "metrics.jsonl"
    assert err[-2] == (
        f"error: could not write the metrics row of iteration 4 to {str(path)!r}: "
        "No space left on device"
    )
    assert err[-1] == f"stopped; continue with resume={run_dir} (from iteration 2)"
    assert not any("Traceback" in line or "Logging error" in line for line in err), err
    assert checkpoint.complete_steps(run_dir) == [2] and _iterations(run_dir) == [2]


def test_an_interrupt_before_any_checkpoint_does_not_offer_resume(
    trainer, tmp_path, stand_in, capsys
):
    stand_in.interrupt = True
    assert train.main([*tiny_run.ARGV, f"run_dir={tmp_path / 'run'}"]) == 130
    err = capsys.readouterr().err
    assert "interrupted before any checkpoint was saved" in err and "resume=" not in err


def test_a_ctrl_c_swallowed_while_the_run_is_set_up_still_stops_it(
    trainer, tmp_path, stand_in, monkeypatch, capsys
):
    """A library that catches the KeyboardInterrupt of a Ctrl-C pressed as a compile ends (as
    jax's compile path can) does not make the run go on: it stops before its first chunk."""
    real = train_step.init_carry

    def init_carry(*args):
        with contextlib.suppress(KeyboardInterrupt):  # as the library does
            signal.raise_signal(signal.SIGINT)
        return real(*args)

    monkeypatch.setattr(train, "init_carry", init_carry)
    run_dir = tmp_path / "run"
    # SIG_IGN where the process started in the background of a shell, else Python's handler
    before = signal.getsignal(signal.SIGINT)
    assert train.main([*tiny_run.ARGV, f"run_dir={run_dir}"]) == 130
    assert stand_in.lengths == []  # no chunk ran
    last = capsys.readouterr().err.splitlines()[-1]
    assert last == f"interrupted before any checkpoint was saved in {run_dir}; nothing to continue"
    assert signal.getsignal(signal.SIGINT) is before


def test_a_second_ctrl_c_waits_for_the_row_and_its_checkpoint(trainer, tmp_path, stand_in):
    """Both Ctrl-C arrive while the first chunk's row is being written: the row and the
    checkpoint of iteration 2 are both kept, and nothing else runs."""
    cfg = dataclasses.replace(trainer[0], num_iterations=6, checkpoint_every=4)

    class SignallingSink:
        def write(self, step, metrics):
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGINT)

        def close(self):
            pass

    sinks = metrics.MultiSink(SignallingSink(), metrics.JsonlSink(tmp_path / "metrics.jsonl"))
    with pytest.raises(KeyboardInterrupt):
        train.train(cfg, tmp_path, sinks=sinks)
    assert checkpoint.all_steps(tmp_path) == [2] and _iterations(tmp_path) == [2]
    assert checkpoint.verify(tmp_path, 2) is None and stand_in.lengths == [2]


def test_summarize_reduces_each_kind_of_stat_by_its_rule():
    chunk = stats.Stats(
        means={"loss/value_loss": np.array([1.0, 3.0]), "env/nan_resets/x": np.array([1.0, 2.0])},
        counts={"env/nan_resets": np.array([1.0, 2.0]), "falls": np.array([4.0, 0.0])},
        latest={"env/terrain_level": np.array([0.5, 1.5])},
        episodes=stats.Episodes(
            count=np.array([2.0, 0.0]),
            return_sum=np.array([3.0, 0.0]),
            length_sum=np.array([100.0, 0.0]),
            sums={"end_roll": np.array([1.0, 0.0]), "distance_m": np.array([7.0, 0.0])},
        ),
    )
    s = stats.summarize(chunk)
    assert s["episode/reward"] == 1.5 and s["episode/length"] == 50.0
    assert s["episode/end_roll"] == 0.5 and s["episode/distance_m"] == 3.5  # per episode
    assert s["episode/count"] == 2.0
    assert s["env/nan_resets"] == 3.0 and s["falls"] == 4.0 and s["env/terrain_level"] == 1.5
    # By its field, not its name: a mean named like a count is still averaged.
    assert s["loss/value_loss"] == 2.0 and s["env/nan_resets/x"] == 1.5
    none = chunk.replace(episodes=jax.tree.map(np.zeros_like, chunk.episodes))
    assert "episode/reward" not in stats.summarize(none)  # no episode finished: no mean


def test_cli_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="valid keys under 'ppo'"):
        config.load(["config=smoke", "ppo.lerning_rate=1e-3"])
    with pytest.raises(ValueError, match="expects int"):
        config.load(["config=smoke", "ppo.num_epochs=2.5"])
    with pytest.raises(ValueError, match="available configs: .*moe_dense"):
        config.load(["config=no_such_config"])
    with pytest.raises(ValueError, match="multiple of iterations_per_chunk"):
        config.load(["config=smoke", "num_iterations=7"])
    for value in ("inf", "nan", "-inf"):  # `not x > 0` lets inf through
        with pytest.raises(
            ValueError, match=f"ppo.learning_rate must be a finite number, got {value}"
        ):
            config.load(["config=smoke", f"ppo.learning_rate={value}"])
    with pytest.raises(ValueError, match="resume directory .*missing' does not exist"):
        config.load([f"resume={tmp_path / 'missing'}"])
    (tmp_path / "not_a_run").mkdir()
    with pytest.raises(ValueError, match="not a run of mjx_parkour.train .*no config.json"):
        config.load([f"resume={tmp_path / 'not_a_run'}"])
    with pytest.raises(ValueError, match="resume_step=N needs resume=RUN_DIR"):
        config.load(["config=smoke", "resume_step=2"])
    assert train.main(["config=smoke", "seed=x"]) == 2
    assert train.main([f"resume={tmp_path / 'missing'}"]) == 2


def test_all_configs_load_and_validate():
    names = [
        "baseline",
        "baseline_modified",
        "moe_dense",
        "moe_sparse",
        "moe_sparse_nodiversity",
        "smoke",
    ]
    cfgs = {n: config.load([f"config={n}"])[0] for n in names}
    assert cfgs["baseline"].env.num_envs == 6144 and cfgs["baseline"].ppo.schedule == "adaptive"
    assert cfgs["baseline"].ppo.clip_value_loss and cfgs["baseline"].ppo.num_epochs == 5
    assert cfgs["baseline_modified"].ppo.schedule == "fixed"
    assert cfgs["moe_dense"].network.top_k is None and cfgs["moe_dense"].ppo.num_minibatches == 1
    assert cfgs["moe_sparse"].network.top_k == 2 and cfgs["moe_sparse"].ppo.num_minibatches == 4
    assert cfgs["moe_sparse_nodiversity"].network.importance_coef == 0.0
    for n in names[1:5]:
        assert cfgs[n].env.num_envs == 2048 and cfgs[n].ppo.num_epochs == 8
        assert cfgs[n].unroll_length == 24


def test_forced_host_devices_shard_the_env_axis(tmp_path):
    """The same trainer on 2 CPU devices: env state split over both, finite losses. (A 4-device
    case ran the same code path and cost 108 s of the suite's 2-core time; dropped.)"""
    num_devices = 2
    code = f"""
import json, sys
sys.path.insert(0, {str(REPO)!r})
import jax
from mjx_parkour import config
from mjx_parkour.train import train
from mjx_parkour.train import metrics as m
assert jax.device_count() == {num_devices}
cfg, _ = config.load(["config=smoke", "env.num_envs=8", "unroll_length=8", "iterations_per_chunk=2",
                      "num_iterations=2", "checkpoint_every=2"])
rows = []
class Sink:
    def write(self, step, metrics): rows.append(dict(metrics))
    def close(self): pass
carry = train.train(cfg, {str(tmp_path)!r}, sinks=Sink())
leaf = carry.env_state.obs
print(json.dumps({{"devices": len(leaf.sharding.device_set), "shape": list(leaf.shape),
                  "shard": list(leaf.addressable_shards[0].data.shape),
                  "value_loss": rows[-1]["loss/value_loss"]}}))
"""
    env = dict(
        os.environ,
        XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} "
        f"--xla_force_host_platform_device_count={num_devices}",
        JAX_PLATFORMS="cpu",
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["devices"] == num_devices and result["shape"][0] == 8
    assert result["shard"][0] == 8 // num_devices
    assert np.isfinite(result["value_loss"])


def test_a_row_that_is_not_written_gets_no_checkpoint(tmp_path, stand_in):
    """A sink that raises (KeyboardInterrupt here, as a Ctrl-C inside it once did) stops the run
    before that chunk's checkpoint, which would be left without its metrics row."""
    cfg = dataclasses.replace(tiny_config(), num_iterations=6, checkpoint_every=2)

    class InterruptingSink:
        def write(self, step, metrics):
            raise KeyboardInterrupt  # during the first chunk's row (iteration 2)

        def close(self):
            pass

    with pytest.raises(KeyboardInterrupt):
        train.train(cfg, tmp_path, sinks=InterruptingSink())
    assert checkpoint.all_steps(tmp_path) == []
    assert checkpoint.read_config(tmp_path)["num_iterations"] == 6


def test_sigint_stops_after_the_running_chunk_and_saves_it(tmp_path):
    """A real SIGINT only asks to stop: the chunk finishes, is saved, and no other one starts."""
    cfg = dataclasses.replace(tiny_config(), num_iterations=6, checkpoint_every=4)
    writes = []

    class SignallingSink:
        def write(self, step, metrics):
            writes.append(step)
            signal.raise_signal(signal.SIGINT)  # as if Ctrl-C came during the first chunk

        def close(self):
            pass

    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        train.train(cfg, tmp_path, sinks=SignallingSink())
    assert len(writes) == 1
    assert checkpoint.all_steps(tmp_path) == [2]
    assert signal.getsignal(signal.SIGINT) is before
