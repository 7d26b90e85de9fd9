"""Portable training states (mjx_parkour.train.portable): export training=true and continue_from=.

Fast tests use hand-made run directories (a real agent, a training item whose env state holds
only the levels and columns: all an export reads of it), so nothing compiles. The slow ones train
the tiny run to iteration 10, export it and go on to 20 with another number of envs, and start a
two-seed continuation.
"""

import dataclasses
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from agents import ppo
from envs import parkour_env, wrappers
from mjx_parkour import checkpoint, export, leaf_tree, saved_policy
from mjx_parkour.config import TrainConfig, configlib, load
from mjx_parkour.train import metrics, portable, train, train_step
from tests import tiny_run

STEP = 4
STATE_FILES = [portable.INFO_FILE, portable.STATE_FILE]
TINY = [*tiny_run.ARGV, "num_iterations=20", "checkpoint_every=10"]


def _tiny(**overrides) -> TrainConfig:
    return dataclasses.replace(load(TINY)[0], **overrides)


@struct.dataclass
class _EnvStandIn:
    """The leaves of an env state that a portable state reads (and the metrics checkpoints drop)."""

    level: jax.Array
    col: jax.Array
    metrics: dict = struct.field(default_factory=dict)


def _fake_run(run_dir: Path, cfg: TrainConfig, step: int = STEP) -> train_step.Carry:
    """A run directory at ``step`` as train leaves it, but for the env state: levels and columns
    only. Rows every 2 iterations up to ``step + 2`` (a row after the step too)."""
    networks = train_step.make_networks(cfg)
    n, seeds = cfg.env.num_envs, cfg.num_seeds
    first = (lambda x: x[0]) if seeds == 1 else (lambda x: x)  # noqa: E731
    keys = jax.random.split(jax.random.key(cfg.seed), seeds)
    init = jax.vmap(lambda k: ppo.init_agent(networks, k, cfg.ppo), out_axes=0)
    agent = jax.tree.map(first, init(keys))
    agent = agent.replace(num_updates=jnp.int32(step), learning_rate=agent.learning_rate * 0.5)
    rng = np.random.default_rng(0)
    level = rng.integers(0, cfg.env.terrain.num_rows, (seeds, n)).astype(np.int32)
    col = np.tile(wrappers.columns(n, cfg.env.terrain.num_cols), (seeds, 1))
    carry = train_step.Carry(
        agent=agent,
        env_state=_EnvStandIn(level=first(level), col=first(col)),
        key=first(keys),
        iteration=jnp.int32(step),
    )
    checkpoint.save(run_dir, step, train.checkpoint_items(carry), configlib.to_dict(cfg))
    sink = metrics.JsonlSink(run_dir / train.METRICS_FILE)
    for it in range(2, step + 3, 2):
        for seed in cfg.seeds:
            row = {"iteration": it, "env/terrain_level": it / 10}
            sink.write(it * cfg.batch_size, row if seeds == 1 else {**row, "seed": seed})
    sink.close()
    return carry


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("fake") / "run"
    return run, _fake_run(run, _tiny())


@pytest.fixture(scope="module")
def state_dir(fake_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("state") / "state"
    assert export.main([f"checkpoint={fake_run[0]}", f"out={out}", "training=true"]) == 0
    return out


def _storable(tree) -> dict:
    return {k: np.asarray(v) for k, v in leaf_tree.to_storable(jax.device_get(tree)).items()}


def _assert_same(a, b) -> None:
    a, b = _storable(a), _storable(b)
    assert a.keys() == b.keys()
    for name, value in a.items():
        assert value.dtype == b[name].dtype and value.tobytes() == b[name].tobytes(), name


def test_the_export_holds_the_agent_key_iteration_and_tiles(fake_run, state_dir):
    run, carry = fake_run
    cfg = _tiny()
    names = sorted(p.name for p in state_dir.iterdir())
    assert names == ["checkpoints", "config.json", *sorted(["metrics.jsonl", *STATE_FILES])]
    info = portable.read_info(state_dir)
    assert info["step"] == STEP and info["num_envs"] == 8 and info["seeds"] == [1]
    assert info["env_steps"] == STEP * cfg.batch_size
    assert info["source"]["run_dir"] == str(run.resolve())
    hist = np.zeros((5, 2), int)
    np.add.at(hist, (carry.env_state.col, carry.env_state.level), 1)
    assert info["levels_per_column"] == hist.tolist()
    with np.load(state_dir / portable.STATE_FILE) as z:
        assert not [n for n in z.files if n.startswith("agent.params.")]  # the policy holds them
        assert {"key", "iteration", "level", "col", "agent.learning_rate"} <= set(z.files)
    state = portable.read(state_dir, cfg)
    _assert_same(state.agent, carry.agent)
    _assert_same(state.key, carry.key)
    np.testing.assert_array_equal(state.level, carry.env_state.level)
    assert [r["iteration"] for r in metrics.read_jsonl(state_dir / "metrics.jsonl")] == [2, 4]
    # Evaluate and render read it as they read a policy export.
    saved_cfg, step, params = saved_policy.load(state_dir)
    assert step == STEP and saved_cfg == cfg
    _assert_same(params, carry.agent.params)


def test_bad_inputs_are_one_clear_error(fake_run, state_dir, tmp_path, capsys):
    run, _ = fake_run
    policy_only = tmp_path / "policy"
    assert export.main([f"checkpoint={run}", f"out={policy_only}"]) == 0
    new = f"run_dir={tmp_path / 'new'}"
    cases = [
        ([f"continue_from={policy_only}", new], "a policy-only export, which evaluates but"),
        ([f"continue_from={run}", new], f"a run directory: resume it with resume={run}"),
        (
            [f"continue_from={state_dir}", "network.actor_hidden=(32,32)", new],
            "the network cannot change when continuing a training state "
            "(network.actor_hidden [64, 64] -> [32, 32])",
        ),
        (
            ["config=moe_dense", f"continue_from={state_dir}", new],
            "cannot change when continuing a training state",
        ),
        ([f"continue_from={state_dir}", "seed=5", new], "seed cannot change when continuing"),
        (
            [f"continue_from={state_dir}", "env.terrain.num_cols=4", new],
            "env.terrain.num_cols cannot change when continuing a training state (5 -> 4)",
        ),
        (
            [f"continue_from={state_dir}", "num_iterations=4", new],
            f"is at iteration {STEP} of num_iterations=4: nothing to train",
        ),
        ([f"resume={state_dir}"], "not a run: go on from it in a new run directory with "),
        ([f"continue_from={state_dir}", f"resume={run}"], "not both"),
        ([f"continue_from={state_dir}", f"run_dir={run}"], "already holds a run"),
    ]
    for argv, message in cases:
        assert train.main(argv) == 2, argv
        assert message in capsys.readouterr().err, argv
    assert not (tmp_path / "new" / "config.json").exists()
    out = f"out={tmp_path / 'again'}"
    assert export.main([f"checkpoint={state_dir}", out, "training=true"]) == 2
    assert "is a portable training state already" in capsys.readouterr().err
    assert export.main([f"checkpoint={policy_only}", out, "training=true"]) == 2
    assert "has no 'training' item" in capsys.readouterr().err


def test_a_damaged_state_file_is_named(state_dir, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(state_dir, copy)
    data = bytearray((copy / portable.STATE_FILE).read_bytes())
    data[len(data) // 2] ^= 1
    (copy / portable.STATE_FILE).write_bytes(bytes(data))
    assert train.main([f"continue_from={copy}", f"run_dir={tmp_path / 'new'}"]) == 2
    err = capsys.readouterr().err
    assert f"{copy / portable.STATE_FILE} differs from its SHA-256" in err
    assert "the copy is incomplete or damaged; copy it again" in err


def test_levels_per_column_are_kept_when_the_number_of_envs_changes():
    num_cols, cap = 5, 3
    rng = np.random.default_rng(1)
    cols = wrappers.columns(40, num_cols)
    levels = rng.integers(0, 10, 40).astype(np.int32)
    same = wrappers.resample_levels(levels, cols, 40, num_cols, cap)
    np.testing.assert_array_equal(same, levels)  # same envs, same columns: each keeps its own
    for n in (8, 23, 40 * 3, 1000):
        new = wrappers.resample_levels(levels, cols, n, num_cols, cap)
        new_cols = wrappers.columns(n, num_cols)
        for c in range(num_cols):
            saved = np.bincount(levels[cols == c], minlength=10) / np.sum(cols == c)
            got = np.bincount(new[new_cols == c], minlength=10)
            # Each level's count within one env of its share of the column's new envs.
            assert np.all(np.abs(got - saved * np.sum(new_cols == c)) < 1), (n, c)
    # A column no saved env was in starts spread over [0, cap], as a fresh run's.
    few = wrappers.resample_levels(np.array([7, 8]), wrappers.columns(2, num_cols), 10, 5, cap)
    assert sorted(few[wrappers.columns(10, num_cols) == 1]) == [0, 2]


def test_a_two_seed_state_exports_whole_or_one_seed(tmp_path):
    cfg = _tiny(num_seeds=2)
    run = tmp_path / "run"
    carry = _fake_run(run, cfg)
    both, one = tmp_path / "both", tmp_path / "one"
    assert export.main([f"checkpoint={run}", f"out={both}", "training=true"]) == 0
    assert export.main([f"checkpoint={run}", f"out={one}", "training=true", "seed=2"]) == 0
    info = portable.read_info(both)
    assert info["seeds"] == [1, 2] and np.shape(info["levels_per_column"]) == (2, 5, 2)
    state = portable.read(both, cfg)
    assert state.level.shape == (2, 8) and state.key.shape == (2,)
    _assert_same(state.agent, carry.agent)
    one_cfg = configlib.load_json(TrainConfig, one / "config.json")
    assert one_cfg.seed == 2 and one_cfg.num_seeds == 1
    seed2 = portable.read(one, one_cfg)
    _assert_same(seed2, portable.select_seed(state, 1))
    rows = metrics.read_jsonl(one / "metrics.jsonl")
    assert [r["iteration"] for r in rows] == [2, 4] and all("seed" not in r for r in rows)


def test_a_sink_opened_before_a_resume_keeps_writing(tmp_path):
    """A notebook builds its sinks before train(resume=True), which drops no row of a run that
    continue_from= has just written: the file stays, and the rows after it land in it."""
    path = tmp_path / "metrics.jsonl"
    sink = metrics.JsonlSink(path)
    sink.write(64, {"iteration": 2})
    assert metrics.truncate_jsonl(path, 2) == []
    sink.write(128, {"iteration": 4})
    sink.close()
    assert [r["iteration"] for r in metrics.read_jsonl(path)] == [2, 4]


# Compiles the tiny env's reset and the trainer's chunk for two numbers of envs.


def _tb_steps(logdir: Path, tag: str) -> list[int]:
    """The steps of ``tag``'s scalars in the event files under ``logdir`` (TFRecord framing)."""
    from tensorboardX.proto import event_pb2

    steps = []
    for path in sorted(logdir.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i < len(data):
            n = int.from_bytes(data[i : i + 8], "little")
            event = event_pb2.Event.FromString(data[i + 12 : i + 12 + n])
            i += 12 + n + 4
            steps += [event.step for v in event.summary.value if v.tag == tag]
    return sorted(steps)


@pytest.mark.slow
def test_a_run_goes_on_from_its_portable_state_with_other_envs(tmp_path):
    """Iteration 10 of the tiny run (8 envs), exported, goes on to 20 with 10 envs and DR from
    iteration 15: the agent at 10 is the run's, each column's level histogram is kept, the rows,
    env steps and TensorBoard events go on from 10 and the DR schedule by the saved iteration."""
    run, state, new = tmp_path / "run", tmp_path / "state", tmp_path / "new"
    assert train.main([*TINY, "num_iterations=10", f"run_dir={run}"]) == 0
    assert export.main([f"checkpoint={run}", f"out={state}", "training=true"]) == 0
    argv = [f"continue_from={state}", f"run_dir={new}", "env.num_envs=10", "num_iterations=20"]
    assert train.main([*argv, "dr_start_iteration=15"]) == 0

    cfg_run = _tiny(num_iterations=10)
    cfg_new = configlib.load_json(TrainConfig, new / "config.json")
    assert cfg_new.env.num_envs == 10 and cfg_new.num_iterations == 20
    assert cfg_new.continued_from == f"{state.resolve()} (iteration 10 of {run.resolve()})"
    assert "not bitwise" in (new / "train.log").read_text()
    env = parkour_env.ParkourEnv(cfg_run.env)
    target = lambda cfg: jax.eval_shape(  # noqa: E731
        lambda: train_step.init_carry(env, train_step.make_networks(cfg), cfg)
    )
    _, at10 = train.restore_carry(run, target(cfg_run), 10)
    _, new10 = train.restore_carry(new, target(cfg_new), 10)
    _assert_same(new10.agent, at10.agent)
    _assert_same(new10.key, at10.key)
    # 8 envs in columns [2, 2, 1, 2, 1] -> 10 in [2, 2, 2, 2, 2]: each column's shares kept.
    old_cols, new_cols = np.asarray(at10.env_state.col), np.asarray(new10.env_state.col)
    np.testing.assert_array_equal(new_cols, wrappers.columns(10, 5))
    for c in range(5):
        old = np.bincount(np.asarray(at10.env_state.level)[old_cols == c], minlength=2)
        got = np.bincount(np.asarray(new10.env_state.level)[new_cols == c], minlength=2)
        np.testing.assert_array_equal(got / got.sum(), old / old.sum(), err_msg=str(c))
    rows_run, rows = tiny_run.rows_without_timings(run), tiny_run.rows_without_timings(new)
    assert [r["iteration"] for r in rows] == list(range(2, 21, 2))
    assert rows[:5] == rows_run  # the curve through 10 is the run's
    assert [r["step"] - rows_run[-1]["step"] for r in rows[5:]] == [160 * k for k in range(1, 6)]
    assert [r["env/dr_on"] for r in rows[5:]] == [0.0, 0.0, 0.5, 1.0, 1.0]
    assert all(np.isfinite(r["loss/value_loss"]) for r in rows)
    assert _tb_steps(new / "tb", "env/terrain_level") == list(range(2, 21, 2))
    assert checkpoint.complete_steps(new) == [10, 20]
    # The continued run resumes exactly as any run does.
    assert train.main([f"resume={new}", "num_iterations=22"]) == 0
    assert [r["iteration"] for r in metrics.read_jsonl(new / "metrics.jsonl")][-1] == 22


@pytest.mark.slow
def test_a_two_seed_state_starts_each_seeds_envs_at_its_own_levels(tmp_path):
    cfg = _tiny(num_seeds=2)
    carry = _fake_run(tmp_path / "run", cfg)
    state = tmp_path / "state"
    assert export.main([f"checkpoint={tmp_path / 'run'}", f"out={state}", "training=true"]) == 0
    new_cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, num_envs=16))
    new_cfg = portable.start_run(new_cfg, state, tmp_path / "new", items=train.checkpoint_items)
    env = parkour_env.ParkourEnv(new_cfg.env)
    target = jax.eval_shape(
        lambda: train_step.init_carry(env, train_step.make_networks(new_cfg), new_cfg)
    )
    _, started = train.restore_carry(tmp_path / "new", target, STEP)
    assert started.env_state.level.shape == (2, 16) and int(started.iteration) == STEP
    _assert_same(started.agent, carry.agent)
    for s in range(2):
        want = wrappers.resample_levels(
            carry.env_state.level[s], carry.env_state.col[s], 16, 5, cfg.env.init_level_cap
        )
        np.testing.assert_array_equal(started.env_state.level[s], want)
    assert not np.array_equal(started.env_state.level[0], started.env_state.level[1])
    rows = metrics.read_jsonl(tmp_path / "new" / "metrics.jsonl")
    assert [(r["iteration"], r["seed"]) for r in rows] == [(2, 1), (2, 2), (4, 1), (4, 2)]
