"""The scanned trainer on a tiny config: finite losses, compile-once, DR switch, exact resume."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_parkour import checkpoint, config, train

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]


def tiny_config() -> config.TrainConfig:
    cfg, _ = config.load(
        [
            "config=smoke",
            "env.num_envs=8",
            "unroll_length=8",
            "iterations_per_chunk=2",
            "num_iterations=4",
            "checkpoint_every=2",
            "dr_start_iteration=3",
        ]
    )
    return cfg


@pytest.fixture(scope="module")
def trainer():
    cfg = tiny_config()
    from envs import parkour_env

    env = parkour_env.ParkourEnv(cfg.env)
    networks = train.make_networks(cfg)
    chunk = train.make_train_chunk(env, networks, cfg)
    fresh = lambda seed=cfg.seed: jax.device_put(  # noqa: E731
        train.init_carry(env, networks, dataclasses.replace(cfg, seed=seed)), jax.devices()[0]
    )
    return cfg, chunk, fresh


def _metrics(m):
    return {k: np.asarray(v) for k, v in m.items()}


def test_chunks_train_switch_dr_and_resume_exactly(trainer, tmp_path):
    cfg, chunk, fresh = trainer
    c0 = fresh()
    c1, m1 = chunk(c0)
    saved = jax.device_get(c1)  # the chunk donates its input; keep a host copy to save
    c2, m2 = chunk(c1)
    m1, m2 = _metrics(m1), _metrics(m2)
    assert chunk._cache_size() == 1, "the second chunk must not recompile"
    assert int(c2.iteration) == 4
    for k, v in {**m1, **m2}.items():
        assert np.all(np.isfinite(v)), k
    # DR switches on at iteration 3, the second step of the second chunk, without a recompile.
    np.testing.assert_array_equal(m1["env/dr_on"], [0, 0])
    np.testing.assert_array_equal(m2["env/dr_on"], [0, 1])
    assert int(c2.agent.num_updates) == 4
    # Exact resume: restore iteration 2 into a carry built with another seed, run the same chunk.
    checkpoint.save(tmp_path, 2, saved, {"name": cfg.name})
    step, restored = checkpoint.restore(tmp_path, fresh(seed=123))
    assert step == 2 and int(restored.iteration) == 2
    restored = jax.device_put(restored, jax.devices()[0])
    _, m2_resumed = chunk(restored)
    assert chunk._cache_size() == 1
    for k, v in _metrics(m2_resumed).items():
        np.testing.assert_array_equal(v, m2[k], err_msg=k)


def test_resume_under_another_contact_budget_says_which_key(trainer, tmp_path):
    cfg, _, fresh = trainer
    checkpoint.save(tmp_path, 2, jax.device_get(fresh()), {"name": cfg.name})
    robot = dataclasses.replace(cfg.env.robot, max_contacts=0)
    other = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, robot=robot))
    with pytest.raises(ValueError, match="another env.robot.max_contacts than 0"):
        train.train(other, tmp_path, resume=True)
    assert checkpoint.all_steps(tmp_path) == [2]  # nothing saved was lost


def test_a_fresh_run_into_a_run_dir_with_checkpoints_is_refused(trainer, tmp_path):
    cfg, _, fresh = trainer
    checkpoint.save(tmp_path, 2, jax.device_get(fresh()), {"name": cfg.name})
    with pytest.raises(ValueError, match=f"continue it with resume={tmp_path}"):
        train.train(cfg, tmp_path)
    assert checkpoint.all_steps(tmp_path) == [2]  # nothing saved was lost


def test_summarize_averages_over_finished_episodes():
    m = {
        "episode/count": np.array([2.0, 0.0]),
        "episode/return_sum": np.array([3.0, 0.0]),
        "episode/length_sum": np.array([100.0, 0.0]),
        "env/nan_resets": np.array([1.0, 2.0]),
        "env/terrain_level": np.array([0.5, 1.5]),
        "loss/value_loss": np.array([1.0, 3.0]),
    }
    s = train.summarize(m)
    assert s["episode/reward"] == 1.5 and s["episode/length"] == 50.0
    assert s["env/nan_resets"] == 3.0 and s["env/terrain_level"] == 1.5
    assert s["loss/value_loss"] == 2.0


def test_cli_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="valid keys under 'ppo'"):
        config.load(["config=smoke", "ppo.lerning_rate=1e-3"])
    with pytest.raises(ValueError, match="expects int"):
        config.load(["config=smoke", "ppo.num_epochs=2.5"])
    with pytest.raises(ValueError, match="available configs: .*moe_dense"):
        config.load(["config=no_such_config"])
    with pytest.raises(ValueError, match="multiple of iterations_per_chunk"):
        config.load(["config=smoke", "num_iterations=7"])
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
from mjx_parkour import config, train
from mjx_parkour import metrics as m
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


def test_interrupt_saves_the_last_finished_chunk(tmp_path):
    """Ctrl-C between chunks keeps the finished iterations, off the checkpoint schedule too."""
    cfg = dataclasses.replace(tiny_config(), num_iterations=6, checkpoint_every=4)

    class InterruptingSink:
        def write(self, step, metrics):
            raise KeyboardInterrupt  # arrives after the first chunk (iteration 2)

        def close(self):
            pass

    with pytest.raises(KeyboardInterrupt):
        train.train(cfg, tmp_path, sinks=InterruptingSink())
    assert checkpoint.all_steps(tmp_path) == [2]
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
