"""num_seeds=N: the host loop's rows, console, TensorBoard, divergence and resume checks on a
stand-in chunk (fast), then the compiled trainer (slow): seed k of a two-seed run is the run of
seed k alone, a resume of a two-seed run is bitwise, and the seed axis shards over devices."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agents import ppo
from envs import parkour_env
from mjx_parkour import checkpoint, config, leaf_tree
from mjx_parkour.config import configlib
from mjx_parkour.train import loop, metrics, stats, train, train_step
from tests import stand_in_env, tiny_run

REPO = Path(__file__).resolve().parents[1]
TINY = tiny_run.ARGV


def test_a_bad_num_seeds_is_one_clear_error(capsys):
    for value, message in [
        ("0", "num_seeds must be an int >= 1, got 0"),
        ("-2", "num_seeds must be an int >= 1, got -2"),
        ("two", "num_seeds expects int, got 'two'"),
        ("1.5", "num_seeds expects int, got '1.5'"),
    ]:
        with pytest.raises(ValueError, match=message):
            config.load([*TINY, f"num_seeds={value}"])
        assert train.main([*TINY, f"num_seeds={value}"]) == 2
        assert message in capsys.readouterr().err


def test_mesh_splits_the_seed_axis_first_then_each_seeds_envs():
    assert train_step.mesh_shape(1, 8, 4) == (1, 4)
    assert train_step.mesh_shape(2, 8, 2) == (2, 1)
    assert train_step.mesh_shape(4, 8, 8) == (4, 2)
    assert train_step.mesh_shape(3, 8, 2) == (1, 2)  # 3 seeds do not split over 2 devices
    with pytest.raises(ValueError, match=r"env.num_envs \(6\) must divide over 4 devices "):
        train_step.mesh_shape(2, 6, 8)
    with pytest.raises(ValueError, match="or num_seeds a multiple of 8"):
        train_step.mesh_shape(2, 6, 8)


def test_divergence_names_the_seed_and_the_iteration():
    finite = np.ones((3, 3), np.float32)  # [iteration in chunk, seed]
    loss = np.ones((3, 3))
    finite[1, 2], loss[1, 2] = 0, np.nan  # seed 7 at iteration 11
    finite[2, 0] = 0  # seed 5 at iteration 12, its losses finite
    m = _stats({train_step.FINITE_KEY: finite, "loss/value_loss": loss}, np.ones((3, 3)))
    message = loop.divergence(m, first_iteration=10, seeds=(5, 6, 7))
    assert message == (
        "training diverged at iteration 11 in seed 7: loss/value_loss is nan; seed 5 diverged too"
    )
    ok = jax.tree.map(np.ones_like, m)
    assert loop.divergence(ok, first_iteration=10, seeds=(5, 6, 7)) is None


def _stats(means: dict, ones: np.ndarray, **episodes) -> stats.Stats:
    """A chunk's Stats: ``means``, the terrain level 1 and one episode of return 1 and length 1
    each iteration (``episodes`` replaces its sums)."""
    return stats.Stats(
        means=means,
        counts={"env/nan_resets": 0 * ones},
        latest={"env/terrain_level": ones},
        episodes=stats.Episodes(
            **{"count": ones, "return_sum": ones, "length_sum": ones, **episodes}
        ),
    )


def test_seed_summaries_are_each_seeds_own_summary():
    rng = np.random.default_rng(0)
    m = stats.Stats(
        means={"loss/value_loss": rng.uniform(size=(4, 3))},
        counts={"env/nan_resets": rng.uniform(size=(4, 3))},
        latest={"env/terrain_level": rng.uniform(size=(4, 3))},
        episodes=stats.Episodes(*rng.uniform(size=(3, 4, 3))),
    )
    rows = loop.seed_summaries(m, (1, 2, 3))
    for j, row in enumerate(rows):
        assert row.pop(metrics.SEED_KEY) == j + 1
        assert row == stats.summarize(jax.tree.map(lambda v, j=j: v[:, j], m))


@dataclasses.dataclass
class StandIn:
    diverge: tuple[int, int] | None = None  # (iteration, seed index) whose loss is NaN


def _stand_in_carry(cfg: config.TrainConfig) -> train_step.Carry:
    """An N-seed carry of the real layout (SEED_AXES) with tiny leaves, built without the env."""
    n = cfg.num_seeds
    agent = ppo.AgentState(
        params={"w": jnp.arange(n * 3, dtype=jnp.float32).reshape(n, 3)},
        actor_opt_state={"mu": jnp.zeros((n, 3))},
        critic_opt_state=(),
        estimator_opt_state=(),
        history_opt_state=(),
        learning_rate=jnp.full((n,), cfg.ppo.learning_rate, jnp.float32),
        num_updates=jnp.zeros((), jnp.int32),
    )
    return train_step.Carry(
        agent=agent,
        env_state=stand_in_env.EnvState(obs=jnp.zeros((n, cfg.env.num_envs, 2))),
        key=jax.vmap(jax.random.key)(jnp.asarray(cfg.seeds)),
        iteration=jnp.zeros((), jnp.int32),
    )


@pytest.fixture
def stand_in(monkeypatch):
    """train.train without the env or a compiled chunk: the chunk only advances the iteration
    and returns [length, num_seeds] metrics (seed j's terrain level is j)."""
    stand_in = StandIn()

    def make_train_chunk(env, networks, cfg, sharding=None, length=None):
        def chunk(carry):
            iterations = np.asarray(carry.iteration) + 1 + np.arange(length)
            shape = (length, cfg.num_seeds)
            finite = np.ones(shape, np.float32)
            if stand_in.diverge is not None:
                it, j = stand_in.diverge
                finite[iterations == it, j] = 0
            returns = np.tile(np.arange(cfg.num_seeds, dtype=float), (length, 1))
            means = {
                "loss/value_loss": np.where(finite > 0, 1.0, np.nan),
                train_step.FINITE_KEY: finite,
            }
            m = _stats(means, np.ones(shape), return_sum=returns)
            m = m.replace(latest={"env/terrain_level": returns / 2})
            return carry.replace(iteration=carry.iteration + length), m

        return chunk

    monkeypatch.setattr(parkour_env, "ParkourEnv", lambda cfg: None)
    monkeypatch.setattr(train, "init_carry", lambda env, networks, cfg: _stand_in_carry(cfg))
    monkeypatch.setattr(train, "make_train_chunk", make_train_chunk)
    return stand_in


def test_rows_console_and_tensorboard_are_per_seed(tmp_path, stand_in, capsys):
    run = tmp_path / "run"
    assert train.main([*TINY, "num_seeds=3", "seed=4", f"run_dir={run}"]) == 0
    rows = metrics.read_jsonl(run / "metrics.jsonl")
    assert [(r["iteration"], r["seed"]) for r in rows] == [
        (i, s) for i in (2, 4) for s in (4, 5, 6)
    ]
    assert [r[metrics.REWARD_KEY] for r in rows[:3]] == [0.0, 1.0, 2.0]  # seed j's own
    assert {r["step"] for r in rows[3:]} == {2 * 2 * 8 * 8}  # each seed's env steps
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("it ")]
    assert len(lines) == 2 and lines[0].startswith("it 2 | 3 seeds | steps 128 | ")
    assert "terrain 0.50 [0.00, 1.00] | reward 1.00 [0.00, 2.00]" in lines[0]
    for seed in (4, 5, 6):
        assert list((run / "tb" / f"seed_{seed}").glob("events.out.tfevents.*")), seed
    target = jax.eval_shape(lambda: _stand_in_carry(config.load([*TINY, "num_seeds=3"])[0]))
    _, carry = train.restore_carry(run, target)
    assert carry.agent.params["w"].shape == (3, 3) and carry.env_state.obs.shape == (3, 8, 2)
    assert int(carry.iteration) == 4


def test_a_diverged_seed_is_named_and_resume_keeps_num_seeds(tmp_path, stand_in, capsys):
    stand_in.diverge = (3, 1)
    run = tmp_path / "run"
    assert train.main([*TINY, "num_seeds=2", f"run_dir={run}"]) == 3
    err = capsys.readouterr().err
    assert "error: training diverged at iteration 3 in seed 2: loss/value_loss is nan" in err
    assert checkpoint.complete_steps(run) == [2]
    assert train.main([f"resume={run}", "num_seeds=3"]) == 2
    err = capsys.readouterr().err
    assert "num_seeds cannot change on resume (2 -> 3): the saved state holds one state per" in err
    stand_in.diverge = None
    assert train.main([f"resume={run}", "num_iterations=6"]) == 0
    rows = metrics.read_jsonl(run / "metrics.jsonl")
    assert [(r["iteration"], r["seed"]) for r in rows] == [
        (i, s) for i in (2, 4, 6) for s in (1, 2)
    ]
    assert checkpoint.complete_steps(run) == [2, 4, 6]


def test_a_run_saved_before_checkpoints_had_items_resumes(tmp_path, stand_in):
    """A two-seed checkpoint as earlier versions wrote it (one state item: the whole Carry)
    resumes: the carry comes back whole and the new steps are saved as policy and training."""
    cfg = config.load([*TINY, "num_seeds=2"])[0]
    old = _stand_in_carry(cfg).replace(iteration=jnp.int32(2))
    old = old.replace(env_state=stand_in_env.EnvState(obs=jnp.arange(2 * 8 * 2.0).reshape(2, 8, 2)))
    run = tmp_path / "run"
    checkpoint.save(run, 2, {checkpoint.LEGACY_ITEM: old}, configlib.to_dict(cfg))
    assert train.main([f"resume={run}"]) == 0
    assert checkpoint.held_items(run, 2) == [checkpoint.LEGACY_ITEM]
    assert checkpoint.held_items(run, 4) == [checkpoint.POLICY_ITEM, checkpoint.TRAINING_ITEM]
    target = jax.eval_shape(lambda: _stand_in_carry(cfg))
    (_, at2), (_, at4) = train.restore_carry(run, target, 2), train.restore_carry(run, target, 4)
    assert int(at2.iteration) == 2 and int(at4.iteration) == 4
    want, got2, got4 = (leaf_tree.to_storable(c.replace(iteration=0)) for c in (old, at2, at4))
    assert want.keys() == got2.keys() == got4.keys()
    for name, value in want.items():
        np.testing.assert_array_equal(got2[name], value, err_msg=name)
        np.testing.assert_array_equal(
            got4[name], value, err_msg=name
        )  # the stand-in trains nothing


def _tiny(**overrides) -> config.TrainConfig:
    return dataclasses.replace(config.load(TINY)[0], **overrides)


@pytest.fixture(scope="module")
def tiny_env():
    return parkour_env.ParkourEnv(_tiny().env)


@pytest.fixture(scope="module")
def two_seed_run(tiny_env, tmp_path_factory):
    """A two-seed run of 4 iterations (checkpoints 2 and 4) through train.train."""
    run = tmp_path_factory.mktemp("two_seeds") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(parkour_env, "ParkourEnv", lambda cfg: tiny_env)
        train.train(_tiny(num_seeds=2), run)
    return run


def _per_seed(carry: train_step.Carry):
    """The leaves with a seed axis in an N-seed carry (all but the iteration and counter)."""
    return carry.agent.replace(num_updates=None), carry.env_state, carry.key


def _host(x):
    return jax.random.key_data(x) if leaf_tree.is_key(x) else np.asarray(x)


@pytest.mark.slow
def test_seed_k_of_a_two_seed_run_is_the_run_of_seed_k(tiny_env, two_seed_run):
    """Same initial state bitwise; the first iteration's metrics (rollout and update, vmapped)
    to float tolerance. Later iterations drift apart as float differences grow in the physics."""
    cfg2 = _tiny(num_seeds=2)
    networks = train_step.make_networks(cfg2)
    chunk2 = train_step.make_train_chunk(tiny_env, networks, cfg2)
    both = train_step.init_carry(tiny_env, networks, cfg2)
    assert both.iteration.shape == () and both.agent.num_updates.shape == ()
    assert both.key.shape == (2,) and both.agent.learning_rate.shape == (2,)
    alone = [train_step.init_carry(tiny_env, networks, _tiny(seed=seed)) for seed in cfg2.seeds]
    for k in range(2):
        mine = jax.tree.map(lambda x, k=k: x[k], _per_seed(both))
        for a, b in zip(jax.tree.leaves(_per_seed(alone[k])), jax.tree.leaves(mine), strict=True):
            np.testing.assert_array_equal(_host(a), _host(b))
    _, m2 = chunk2(jax.device_put(both, jax.devices()[0]))  # donates both
    chunk1 = train_step.make_train_chunk(tiny_env, networks, _tiny())
    for k in range(2):
        _, m1 = chunk1(jax.device_put(alone[k], jax.devices()[0]))
        both_named = stats.named(m2)
        for name, v in stats.named(m1).items():
            v, w = np.asarray(v), np.asarray(both_named[name])[:, k]
            assert np.all(np.isfinite(w)), name
            np.testing.assert_allclose(w[0], v[0], rtol=1e-4, atol=1e-6, err_msg=name)
    rows = metrics.read_jsonl(two_seed_run / "metrics.jsonl")
    assert [(r["iteration"], r["seed"]) for r in rows] == [(2, 1), (2, 2), (4, 1), (4, 2)]


@pytest.mark.slow
def test_resume_of_a_two_seed_run_is_bitwise(tiny_env, two_seed_run, tmp_path, monkeypatch):
    run = tmp_path / "run"
    shutil.copytree(two_seed_run, run)
    monkeypatch.setattr(parkour_env, "ParkourEnv", lambda cfg: tiny_env)
    train.train(_tiny(num_seeds=2), run, resume=True, resume_step=2)

    assert tiny_run.rows_without_timings(run) == tiny_run.rows_without_timings(two_seed_run)
    cfg2 = _tiny(num_seeds=2)
    target = jax.eval_shape(
        lambda: train_step.init_carry(tiny_env, train_step.make_networks(cfg2), cfg2)
    )
    got = leaf_tree.to_storable(train.restore_carry(run, target, 4)[1])
    want = leaf_tree.to_storable(train.restore_carry(two_seed_run, target, 4)[1])
    assert got.keys() == want.keys()
    for name, value in got.items():
        assert np.asarray(value).tobytes() == np.asarray(want[name]).tobytes(), name


@pytest.mark.slow
def test_forced_host_devices_shard_the_seed_axis(tmp_path):
    """Two seeds on 2 CPU devices: one seed's params and envs on each device, finite rows."""
    code = f"""
import json, sys
sys.path.insert(0, {str(REPO)!r})
import jax
from mjx_parkour import config
from mjx_parkour.train import train
assert jax.device_count() == 2
cfg, _ = config.load({TINY!r} + ["num_seeds=2", "num_iterations=2"])
rows = []
class Sink:
    def write(self, step, metrics): rows.append(dict(metrics))
    def close(self): pass
carry = train.train(cfg, {str(tmp_path)!r}, sinks=Sink())
obs, w = carry.env_state.obs, jax.tree.leaves(carry.agent.params)[0]
print(json.dumps({{"obs": list(obs.addressable_shards[0].data.shape), "obs_shape": list(obs.shape),
                  "params": list(w.addressable_shards[0].data.shape), "w_shape": list(w.shape),
                  "devices": len(obs.sharding.device_set),
                  "rows": [[r["seed"], r["loss/value_loss"]] for r in rows]}}))
"""
    env = dict(
        os.environ,
        XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2",
        JAX_PLATFORMS="cpu",
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["devices"] == 2
    assert result["obs"] == [1, *result["obs_shape"][1:]] and result["obs_shape"][:2] == [2, 8]
    assert result["params"] == [1, *result["w_shape"][1:]]
    assert [s for s, _ in result["rows"]] == [1, 2]
    assert all(np.isfinite(v) for _, v in result["rows"])
