"""mjx_parkour.evaluate: scoring rules, the rocky course, a zero-action policy, compile count, CLI.

One smoke-config evaluator (2 robots, 1 s) is compiled once for the module and shared.
"""

import dataclasses
import json
import re
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agents import ppo
from configs import smoke
from envs import a1, terrain, tiles, wrappers
from mjx_parkour import checkpoint, export, saved_policy
from mjx_parkour.evaluate import course as course_lib
from mjx_parkour.evaluate import evaluate, report, student_eval
from mjx_parkour.train import metrics, train, train_step

NUM_ROBOTS = 2
TIME_LIMIT_S = 1.0  # 50 control steps


def _lanes(num_robots: int) -> course_lib.Lanes:
    return course_lib.Lanes(
        start_xy=jnp.tile(jnp.array([[1.0, 2.0]]), (num_robots, 1)),
        goal_xy=jnp.tile(jnp.array([[13.0, 2.0]]), (num_robots, 1)),
        y_bounds=jnp.tile(jnp.array([[0.0, 4.0]]), (num_robots, 1)),
    )


def test_success_detection_on_synthetic_trajectories():
    scoring = course_lib.Scoring(goal_radius_m=0.3, ctrl_dt=0.02, limit_steps=50)
    steps, robots = 60, 7
    xy = np.tile(np.array([1.0, 2.0]), (steps, robots, 1))
    fell = np.zeros((steps, robots), bool)
    last_waypoint = np.zeros((steps, robots), bool)
    xy[9:, 0] = (13.0 - 0.29, 2.0)  # just inside the radius at step 10 ...
    fell[19, 0] = True  # ... then falls: already finished, so it does not count
    xy[9:, 1] = (13.0 - 0.31, 2.0)  # just outside
    xy[49:, 2] = (13.0, 2.0)  # at the goal on the last step of the limit
    xy[50:, 3] = (13.0, 2.0)  # one step after the limit
    xy[29, 4], fell[29, 4] = (13.0, 2.0), True  # tumbles into the goal: a fall, not a success
    xy[4, 5] = (7.0, 4.2)  # leaves the tile sideways for one step
    xy[19:, 6], last_waypoint[19:, 6] = (12.0, 2.0), True  # the env's last-waypoint truncation

    out = course_lib.score_trajectory(
        jnp.asarray(xy), jnp.asarray(fell), jnp.asarray(last_waypoint), _lanes(robots), scoring
    )
    out = jax.tree.map(np.asarray, out)
    np.testing.assert_array_equal(out.success, [True, False, True, False, False, False, True])
    np.testing.assert_allclose(out.time_to_goal_s[[0, 2, 6]], [0.2, 1.0, 0.4], rtol=1e-6)
    assert np.isinf(out.time_to_goal_s[[1, 3, 4, 5]]).all()
    np.testing.assert_array_equal(out.falls, [0, 0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(out.exits, [0, 0, 0, 0, 0, 1, 0])
    np.testing.assert_allclose(out.progress_m[[0, 1, 3, 4, 5]], [11.71, 11.69, 0, 0, 0], atol=1e-5)


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (0, 10, 0.0, 0.2775),
        (3, 10, 0.1078, 0.6032),
        (50, 100, 0.4038, 0.5962),
        (10, 10, 0.7225, 1.0),
    ],
)
def test_wilson_interval_known_values(k, n, lo, hi):
    got = report.wilson_interval(k, n)
    np.testing.assert_allclose(got, (lo, hi), atol=1e-4)
    assert (got[0] == 0.0) == (k == 0) and (got[1] == 1.0) == (k == n)


def test_summary_counts_first_try_successes_apart():
    # summarize reads only the lanes' ends and whether the course is a rocky field.
    lanes = types.SimpleNamespace(
        start_xy=jnp.zeros((4, 2)), goal_xy=jnp.tile(jnp.array([12.0, 0.0]), (4, 1))
    )
    course = types.SimpleNamespace(lanes=lanes, tiles=types.SimpleNamespace(field_extent_m=(3, 11)))
    out = course_lib.Outcome(
        success=jnp.array([True, True, True, False]),
        time_to_goal_s=jnp.array([10.0, 30.0, 50.0, jnp.inf]),
        falls=jnp.array([0, 2, 0, 5], jnp.int32),
        exits=jnp.array([0, 0, 1, 0], jnp.int32),
        progress_m=jnp.array([12.0, 12.0, 12.0, 3.0]),
    )
    row = report.summarize(out, course)
    assert row["successes"] == 3 and row["first_try_successes"] == 1
    assert row["first_try_ci95"] == list(report.wilson_interval(1, 4))
    assert row["mean_time_to_goal_s"] == 30.0 and row["robots_fallen"] == 2


def test_rock_height_scale_makes_the_same_field_taller():
    cfg = smoke.get_config()
    base, _, _ = evaluate.benchmark_setup(cfg, "rocky_field", "report")
    tall, _, _ = evaluate.benchmark_setup(cfg, "rocky_field", "report", rock_height_scale=1.5)
    assert tall.rocky.height_m == pytest.approx((0.12, 0.45))
    assert base.rocky.height_m == tiles.RockyConfig().height_m
    h0 = course_lib.course_tiles(base, cfg.env.terrain).heights_m
    h1 = course_lib.course_tiles(tall, cfg.env.terrain).heights_m
    assert h1.max() > h0.max() + 0.05  # same rocks (same seed), taller peaks
    for bad in (0.0, float("inf")):
        with pytest.raises(ValueError, match="rock_height_scale must be a finite number > 0"):
            evaluate.benchmark_setup(cfg, "rocky_field", "report", rock_height_scale=bad)
    with pytest.raises(ValueError, match="rock_height_scale applies to benchmark=rocky_field"):
        evaluate.benchmark_setup(cfg, "training_terrains", "report", rock_height_scale=2.0)


def test_rocky_course_fixed_by_seed_lanes_cross_the_field():
    cfg = smoke.get_config()
    course, robots, limit = evaluate.benchmark_setup(cfg, "rocky_field", "report")
    assert (robots, limit, course.field_seeds) == (10, 75.0, ((0,),))
    stat, robots, _ = evaluate.benchmark_setup(cfg, "rocky_field", "statistical", field_seed=5)
    assert robots >= 1000 and len({s for row in stat.field_seeds for s in row}) == 32
    assert min(min(row) for row in stat.field_seeds) == 5

    tiles = course_lib.course_tiles(course, cfg.env.terrain)
    again = course_lib.course_tiles(course, cfg.env.terrain)
    other_course = dataclasses.replace(course, field_seeds=((1,),))
    other = course_lib.course_tiles(other_course, cfg.env.terrain)
    np.testing.assert_array_equal(tiles.heights_m, again.heights_m)
    assert not np.array_equal(tiles.heights_m, other.heights_m)
    # Never a training type, and not in the grid the policies train on.
    assert set(tiles.col_names) == {"rocky"} and "rocky" not in cfg.env.terrain.types
    assert (terrain.build_grid(cfg.env.terrain).col_types >= 0).all()

    offsets = np.linspace(-1.0, 1.0, 10)
    grid = course_lib.lane_grid(tiles, np.zeros((10, 2), int), offsets)
    x0, x1, y0, y1 = tiles.field_extent_m[0, 0]
    starts, goals = grid.origins[0, :, :2], grid.final_goals[0]
    np.testing.assert_allclose(starts[:, 1], 2.0 + offsets, atol=1e-6)
    np.testing.assert_allclose(goals[:, 1], starts[:, 1])  # straight lanes along x
    assert (starts[:, 0] < x0).all() and (goals[:, 0] > x1).all()
    assert ((goals[:, 1] > y0) & (goals[:, 1] < y1)).all()
    h, border = cfg.env.terrain.horizontal_scale_m, cfg.env.terrain.border_m
    ix = slice(round((x0 + border) / h), round((x1 + border) / h))
    for y in starts[:, 1]:  # every lane's 0.3 m wide corridor crosses rocks
        iy = slice(round((y - 0.15 + border) / h), round((y + 0.15 + border) / h))
        assert tiles.heights_m[ix, iy].max() > 0.1
        start_cell = round((starts[0, 0] + border) / h), round((y + border) / h)
        assert abs(tiles.heights_m[start_cell]) <= 0.06 + 1e-6  # flat start: roughness only


def test_training_terrains_setup_and_table():
    cfg = smoke.get_config()
    course, robots, limit = evaluate.benchmark_setup(cfg, "training_terrains", "report")
    assert (robots, limit, course.goal_radius_m) == (10, cfg.env.episode_length_s, 0.0)
    assert evaluate.benchmark_setup(cfg, "training_terrains", "statistical")[1] >= 1000
    tiles = course_lib.course_tiles(course, cfg.env.terrain)
    tile_ij = np.array([[0, 0], [0, 0], [1, 0], [1, 4], [0, 3]])
    success = np.array([True, False, True, False, True])
    progress = np.array([1.0, 0.5, 1.0, 0.25, 1.0])
    table = report.per_type_level(success, tiles, tile_ij, progress)
    first, last, fourth = tiles.col_names[0], tiles.col_names[4], tiles.col_names[3]
    assert table[first] == {
        "levels": [0, 1],
        "success_rate": [0.5, 1.0],
        "num_robots": [2, 1],
        "progress": [0.75, 1.0],
    }
    assert table[last]["success_rate"] == [0.0] and table[fourth]["success_rate"] == [1.0]
    assert table[last]["progress"] == [0.25]
    assert "progress" not in report.per_type_level(success, tiles, tile_ij)[first]
    row = {
        "benchmark": "training_terrains",
        "protocol": "report",
        "checkpoint": "run",
        "step": 1,
        "ci95": [0.0, 1.0],
        "mean_time_to_goal_s": None,
        "num_robots": 5,
        "first_try_successes": 3,
        "falls_per_robot": 0.0,
        "mean_progress_m": 1.0,
        "course_length_m": 2.0,
        "success_rate": 0.6,
        "by_type": table,
    }
    text = report.format_table(row)
    assert "success % per type" in text and "mean progress % per type" in text
    progress_rows = [r.split() for r in text.split("mean progress % per type")[1].splitlines()]
    assert [last, "25"] in [r[:2] for r in progress_rows]
    with pytest.raises(ValueError, match="benchmark must be one of"):
        evaluate.benchmark_setup(cfg, "stairs")
    with pytest.raises(ValueError, match="protocol must be one of"):
        evaluate.benchmark_setup(cfg, "rocky_field", "quick")


def test_time_limits_that_would_overflow_or_give_no_step_are_refused(capsys):
    """time_limit_s=inf raised OverflowError; below one control step (0.02 s) it scored
    0 policy steps as "0 % success" with exit 0."""
    cfg = smoke.get_config()
    for limit in (0.01, 0.0, -3.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="time_limit_s must be a finite number of seconds"):
            evaluate.benchmark_setup(cfg, "rocky_field", "report", 2, limit)
    assert evaluate.benchmark_setup(cfg, "rocky_field", "report", 2, 0.02)[2] == 0.02
    with pytest.raises(ValueError, match="num_robots must be >= 1, got 0"):
        evaluate.benchmark_setup(cfg, "rocky_field", "report", 0, 1.0)
    for value in ("inf", "nan"):
        assert evaluate.main(["checkpoint=run", f"time_limit_s={value}"]) == 2
        assert f"time_limit_s must be a finite number, got {value}" in capsys.readouterr().err


def test_an_unwritable_out_is_refused_before_anything_is_evaluated(tmp_path, capsys, monkeypatch):
    """out= was opened only after the whole evaluation (compile and run), with a bare errno."""

    def evaluated(*args, **kwargs):
        raise AssertionError("evaluated before out= was checked")

    monkeypatch.setattr(evaluate, "run_benchmark", evaluated)
    monkeypatch.setattr(student_eval, "run_benchmark", evaluated)
    (tmp_path / "file").write_text("kept")
    (tmp_path / "dir").mkdir()
    run = f"checkpoint={tmp_path / 'run'}"
    for out, why in [
        (tmp_path / "file" / "rows.jsonl", f"{str(tmp_path / 'file')!r} is not a directory"),
        (tmp_path / "file" / "a" / "rows.jsonl", f"{str(tmp_path / 'file')!r} is not a directory"),
        (tmp_path / "dir", "Is a directory"),
    ]:
        assert evaluate.main([run, f"out={out}"]) == 2
        err = capsys.readouterr().err
        assert err == f"error: cannot write out={str(out)!r}: {why}; give a writable file\n", err

    def refused(*args, **kwargs):
        raise ValueError("no such run")

    # A writable out= is left as it was when the evaluation fails: no empty file, no directory.
    monkeypatch.setattr(evaluate, "run_benchmark", refused)
    assert evaluate.main([run, f"out={tmp_path / 'new' / 'rows.jsonl'}"]) == 2
    assert capsys.readouterr().err == "error: no such run\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir", "file"]
    assert (tmp_path / "file").read_text() == "kept" and not any((tmp_path / "dir").iterdir())


@dataclasses.dataclass
class _Fixture:
    cfg: object
    evaluator: evaluate.Evaluator
    params: dict
    zero_params: dict


@pytest.fixture(scope="module")
def smoke_eval() -> _Fixture:
    cfg = smoke.get_config()
    evaluator = evaluate.make_evaluator(cfg, course_lib.CourseConfig(), NUM_ROBOTS, TIME_LIMIT_S)
    params = ppo.init_agent(evaluator.networks, jax.random.key(0), cfg.ppo).params
    # Every actor weight zero: experts, gate and encoders output 0, so the action is 0.
    zero = dict(params, actor=jax.tree.map(jnp.zeros_like, params["actor"]))
    return _Fixture(cfg=cfg, evaluator=evaluator, params=params, zero_params=zero)


@pytest.mark.slow
def test_zero_action_policy_scores_zero(smoke_eval):
    obs = jax.random.normal(jax.random.key(1), (NUM_ROBOTS, 753))
    action = ppo.act_deterministic(smoke_eval.evaluator.networks, smoke_eval.zero_params, obs)
    np.testing.assert_array_equal(action, 0.0)
    out = evaluate.evaluate(
        smoke_eval.zero_params, smoke_eval.cfg, jax.random.key(2), NUM_ROBOTS, TIME_LIMIT_S
    )
    assert out.success.shape == (NUM_ROBOTS,) and not out.success.any()
    assert np.isinf(np.asarray(out.time_to_goal_s)).all()
    np.testing.assert_array_equal(out.falls, 0)  # it stands at its start
    assert float(out.progress_m.max()) < 0.3
    row = report.summarize(out, smoke_eval.evaluator.course)
    assert row["success_rate"] == 0.0 and row["ci95"][0] == 0.0 and row["course_length_m"] == 12.0


@pytest.mark.slow
def test_rollout_resets_exits_freezes_finishers_and_compiles_once(smoke_eval):
    ev = smoke_eval.evaluator
    lanes = ev.course.lanes
    # Robot 0's goal is its own start (done at step 1); robot 1's tile excludes its start, so
    # every step is an exit followed by a reset to the start.
    lanes = lanes.replace(
        goal_xy=lanes.goal_xy.at[0].set(lanes.start_xy[0]),
        y_bounds=lanes.y_bounds.at[1].set(jnp.array([10.0, 11.0])),
    )
    args = jax.device_put((smoke_eval.params, jax.random.key(3), lanes), jax.devices()[0])
    out, _ = ev.run(*args)
    np.testing.assert_array_equal(out.success, [True, False])
    np.testing.assert_allclose(out.time_to_goal_s[0], ev.scoring.ctrl_dt, rtol=1e-6)
    np.testing.assert_array_equal(out.exits, [0, ev.scoring.limit_steps])
    evaluate.evaluate(
        smoke_eval.params, smoke_eval.cfg, jax.random.key(4), NUM_ROBOTS, TIME_LIMIT_S
    )
    evaluate.evaluate(smoke_eval.zero_params, smoke_eval.cfg, jax.random.key(5), 2, 1.0)
    assert ev.run._cache_size() == 1


def _save_fresh_run(run_dir: Path, cfg, saved_cfg, env, step: int = 0) -> dict:
    """A checkpoint of an untrained Carry (env state zeros) without compiling the env."""
    agent = ppo.init_agent(train_step.make_networks(cfg), jax.random.key(7), cfg.ppo)
    shapes = jax.eval_shape(lambda k: wrappers.reset(env, k, cfg.env.num_envs), jax.random.key(0))

    def concrete(s):
        if jax.dtypes.issubdtype(s.dtype, jax.dtypes.prng_key):
            return jax.random.split(jax.random.key(0), s.shape[0])
        return jnp.zeros(s.shape, s.dtype)

    carry = train_step.Carry(
        agent=agent,
        env_state=jax.tree.map(concrete, shapes),
        key=jax.random.key(1),
        iteration=jnp.zeros((), jnp.int32),
    )
    checkpoint.save(run_dir, step, train.checkpoint_items(carry), saved_cfg)
    return agent.params


@pytest.mark.slow
def test_checkpoint_restore_cli_and_bad_checkpoints(smoke_eval, tmp_path, capsys):
    cfg, env = smoke_eval.cfg, smoke_eval.evaluator.course.env
    run_dir = tmp_path / "run"
    saved = _save_fresh_run(run_dir, cfg, cfg, env)
    loaded_cfg, step = saved_policy.load_config(run_dir)
    assert (loaded_cfg, step) == (cfg, 0)
    restored = saved_policy.restore_params(run_dir, loaded_cfg, step)
    for a, b in zip(jax.tree.leaves(saved), jax.tree.leaves(restored), strict=True):
        np.testing.assert_array_equal(a, b)

    out = tmp_path / "results.jsonl"
    argv = [f"checkpoint={run_dir}", f"num_robots={NUM_ROBOTS}", f"time_limit_s={TIME_LIMIT_S}"]
    hits = evaluate.make_evaluator.cache_info().hits
    assert evaluate.main([*argv, f"out={out}"]) == 0
    # The CLI reused the fixture's evaluator (same config, course, robots and time limit).
    assert evaluate.make_evaluator.cache_info().hits == hits + 1
    row = json.loads(out.read_text().splitlines()[-1])
    assert row["benchmark"] == "rocky_field" and row["step"] == 0 and row["num_robots"] == 2
    assert row["field_seeds"] == [[0]] and 0.0 <= row["success_rate"] <= 1.0
    assert row["robot"] == a1.collision_set(cfg.env.robot)  # which robot, for the tables
    assert row["command"] == " ".join(["python -m mjx_parkour.evaluate", *argv, f"out={out}"])
    assert re.fullmatch(r"\d{4}-\d{2}-\d{2}", row["date"])
    assert "rocky_field / report" in capsys.readouterr().out

    # A policy-only export evaluates like the run and holds no training state.
    exported = tmp_path / "export"
    assert export.main([f"checkpoint={run_dir}", f"out={exported}"]) == 0
    assert checkpoint.held_items(exported, 0) == [checkpoint.POLICY_ITEM]
    assert saved_policy.load_config(exported) == (cfg, 0)
    again = saved_policy.restore_params(exported, cfg, 0)
    for a, b in zip(jax.tree.leaves(saved), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)
    assert evaluate.main([f"checkpoint={exported}", *argv[1:]]) == 0
    assert evaluate.make_evaluator.cache_info().hits == hits + 2
    key = jax.random.key(0)
    full = train_step.Carry(
        agent=jax.eval_shape(
            lambda k: ppo.init_agent(train_step.make_networks(cfg), k, cfg.ppo), key
        ),
        env_state=jax.eval_shape(lambda k: wrappers.reset(env, k, cfg.env.num_envs), key),
        key=jax.eval_shape(lambda: key),
        iteration=jax.ShapeDtypeStruct((), jnp.int32),
    )
    with pytest.raises(ValueError, match="no 'training' item .*export.*cannot be resumed"):
        train.restore_carry(exported, full, 0)
    for args, message in [
        ([f"checkpoint={run_dir}", f"out={exported}"], "already holds checkpoints"),
        ([f"checkpoint={run_dir}"], "missing required keys: out"),
        ([f"checkpoint={tmp_path / 'missing'}", f"out={tmp_path / 'x'}"], "does not exist"),
        ([f"checkpoint={run_dir}", f"out={tmp_path / 'x'}", "step=7"], "available steps: 0"),
        ([f"checkpoint={run_dir}", "dir=x"], "unknown key 'dir'; valid keys at the top level"),
    ]:
        capsys.readouterr()
        assert export.main(args) == 2, args
        assert message in capsys.readouterr().err, args
    assert not (tmp_path / "x").exists()  # nothing written on bad input

    other = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, actor_hidden=(32,)))
    mismatched = tmp_path / "mismatched"
    _save_fresh_run(mismatched, cfg, other, env)  # arrays of cfg, config of `other`
    (tmp_path / "empty").mkdir()
    cases = [
        ([f"checkpoint={tmp_path / 'missing'}"], "'.*missing' does not exist"),
        ([f"checkpoint={tmp_path / 'empty'}"], "no checkpoints in '.*empty/checkpoints'"),
        ([*argv, "step=7"], "no checkpoint step 7 in .*; available steps: 0"),
        ([f"checkpoint={mismatched}", *argv[1:]], "does not match the target state .*actor"),
        (["num_robots=2"], "missing required keys: checkpoint"),
        ([*argv, "robots=3"], "unknown key 'robots' .*; valid keys .*: benchmark, checkpoint"),
        ([*argv, "benchmark=stairs"], "benchmark must be one of"),
    ]
    for args, message in cases:
        capsys.readouterr()
        assert evaluate.main(args) == 2, args
        assert re.search(message, capsys.readouterr().err), args

    # A damaged newest step: named, and the previous complete one evaluated; step= of it fails.
    _save_fresh_run(run_dir, cfg, cfg, env, step=5)
    damaged = run_dir / "checkpoints" / "5"
    for p in (damaged / checkpoint.POLICY_ITEM).rglob("*"):
        if p.is_file() and p.parent.name == "d":
            p.write_bytes(p.read_bytes()[:10])
    capsys.readouterr()
    assert evaluate.main([*argv, f"out={out}"]) == 0
    assert json.loads(out.read_text().splitlines()[-1])["step"] == 0
    assert f"skipping damaged checkpoint {damaged}" in capsys.readouterr().err
    assert evaluate.main([*argv, "step=5"]) == 2
    err = capsys.readouterr().err
    assert "checkpoint step 5 is incomplete or damaged" in err and "complete steps: 0" in err
    assert "Traceback" not in err and "Exception ignored" not in err


def _save_two_seed_run(
    run_dir: Path, step: int = 3, wild: float = 1.0, legacy: bool = False
) -> tuple[object, dict]:
    """A two-seed training checkpoint (agents of seeds 1 and 2, no env state), like train's;
    ``wild`` scales seed 2's actor weights (30: its robots flail); ``legacy``
    saves it as earlier versions did, the whole carry as one state item."""
    cfg = dataclasses.replace(smoke.get_config(), num_seeds=2)
    networks = train_step.make_networks(cfg)
    keys = jax.random.split(jax.random.key(9), 2)
    init = lambda k: ppo.init_agent(networks, k, cfg.ppo)  # noqa: E731
    agent = jax.vmap(init, out_axes=train_step.SEED_AXES.agent)(keys)
    actor = jax.tree.map(lambda x: x.at[1].multiply(wild), agent.params["actor"])
    agent = agent.replace(params={**agent.params, "actor": actor})
    carry = train_step.Carry(agent=agent, env_state=None, key=None, iteration=jnp.int32(step))
    items = {checkpoint.LEGACY_ITEM: carry} if legacy else train.checkpoint_items(carry)
    checkpoint.save(run_dir, step, items, cfg)
    return cfg, agent.params


def _assert_same(a, b) -> None:
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


def test_export_of_a_two_seed_run_writes_one_seed_or_all(tmp_path, capsys):
    run = tmp_path / "run"
    cfg, params = _save_two_seed_run(run)
    assert saved_policy.load_config(run) == (cfg, 3)
    # What render and distill's teacher= read: one agent, which a two-seed run must be told.
    with pytest.raises(ValueError, match=r"holds the agents of 2 seeds \(1, 2\); pick one: "):
        saved_policy.restore_params(run, cfg, 3)
    _assert_same(
        saved_policy.restore_params(run, cfg, 3, seed=2), jax.tree.map(lambda x: x[1], params)
    )

    assert export.main([f"checkpoint={run}", f"out={tmp_path / 's2'}", "seed=2"]) == 0
    one, step = saved_policy.load_config(tmp_path / "s2")
    assert (one, step) == (dataclasses.replace(cfg, seed=2, num_seeds=1), 3)
    _assert_same(
        saved_policy.restore_params(tmp_path / "s2", one, step),
        jax.tree.map(lambda x: x[1], params),
    )
    assert export.main([f"checkpoint={run}", f"out={tmp_path / 'all'}"]) == 0
    assert saved_policy.load_config(tmp_path / "all") == (cfg, 3)
    _assert_same(saved_policy.restore_seed_params(tmp_path / "all", cfg, 3), params)
    for seed, message in [
        ("5", f"seed 5 is not a seed of {run}; its seeds: 1, 2"),
        ("x", "seed expects int | one of 'all', got 'x'"),
    ]:
        capsys.readouterr()
        assert export.main([f"checkpoint={run}", f"out={tmp_path / 'x'}", f"seed={seed}"]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="seed 1 is not a seed of .*; its seeds: 2$"):
        saved_policy.restore_params(tmp_path / "s2", one, step, seed=1)


def test_a_run_saved_before_checkpoints_had_items_reads_and_exports(tmp_path):
    run = tmp_path / "run"
    cfg, params = _save_two_seed_run(run, legacy=True)
    assert checkpoint.held_items(run, 3) == [checkpoint.LEGACY_ITEM]
    one = saved_policy.restore_params(run, cfg, 3, seed=2)
    _assert_same(one, jax.tree.map(lambda x: x[1], params))
    # The export writes it in today's layout: a policy item, read the same way.
    assert export.main([f"checkpoint={run}", f"out={tmp_path / 'new'}"]) == 0
    assert checkpoint.held_items(tmp_path / "new", 3) == [checkpoint.POLICY_ITEM]
    _assert_same(saved_policy.restore_seed_params(tmp_path / "new", cfg, 3), params)


def test_an_n_seed_row_has_each_seed_the_seed_mean_and_the_pooled_wilson_interval():
    lanes = types.SimpleNamespace(
        start_xy=jnp.zeros((4, 2)), goal_xy=jnp.tile(jnp.array([12.0, 0.0]), (4, 1))
    )
    course = types.SimpleNamespace(lanes=lanes, tiles=types.SimpleNamespace(field_extent_m=(3, 11)))

    def outcome(successes):
        success = jnp.arange(4) < successes
        return course_lib.Outcome(
            success=success,
            time_to_goal_s=jnp.where(success, 20.0, jnp.inf),
            falls=jnp.zeros(4, jnp.int32),
            exits=jnp.zeros(4, jnp.int32),
            progress_m=jnp.where(success, 12.0, 6.0),
        )

    row = report.summarize_seeds([outcome(k) for k in (1, 2, 4)], course, (1, 2, 3))
    assert [(s["seed"], s["successes"]) for s in row["per_seed"]] == [(1, 1), (2, 2), (3, 4)]
    assert row["per_seed"][0]["ci95"] == list(report.wilson_interval(1, 4))
    assert (row["num_robots"], row["successes"], row["robots_per_seed"]) == (12, 7, 4)
    assert row["ci95"] == list(report.wilson_interval(7, 12))  # pooled over every robot
    mean, lo, hi = metrics.seed_interval([0.25, 0.5, 1.0])
    assert row["seed_mean_success_rate"] == pytest.approx(mean) == pytest.approx(7 / 12)
    assert row["seed_ci95"] == [max(lo, 0.0), min(hi, 1.0)] and row["seed_ci95"][1] == 1.0
    assert "Student t over the per-seed success rates" in row["seed_ci_method"]
    table = report.format_table(
        {"benchmark": "rocky_field", "protocol": "report", "checkpoint": "run", "step": 3, **row}
    )
    assert "(3 seeds x 4 robots, pooled)" in table
    assert (
        "over 3 seeds: mean 58.3% [" in table and "per seed: 1: 25.0%, 2: 50.0%, 3: 100.0%" in table
    )


@pytest.mark.slow
def test_a_two_seed_run_evaluates_each_seed_with_one_compiled_rollout(smoke_eval, tmp_path):
    run = tmp_path / "run"
    cfg, params = _save_two_seed_run(run, wild=30.0)
    hits = evaluate.make_evaluator.cache_info().hits
    bench = course_lib.Benchmark(num_robots=NUM_ROBOTS, time_limit_s=TIME_LIMIT_S, seed=4)
    row = evaluate.run_benchmark(run, bench)
    assert evaluate.make_evaluator.cache_info().hits == hits + 1  # the fixture's evaluator
    assert [s["seed"] for s in row["per_seed"]] == [1, 2] and row["num_seeds"] == 2
    assert row["num_robots"] == 2 * NUM_ROBOTS and row["robots_per_seed"] == NUM_ROBOTS
    for k, entry in enumerate(row["per_seed"]):  # each seed's own policy, same robots and key
        alone = evaluate.evaluate(
            jax.tree.map(lambda x, k=k: x[k], params),
            smoke_eval.cfg,
            jax.random.key(4),
            NUM_ROBOTS,
            TIME_LIMIT_S,
        )
        want = report.summarize(alone, smoke_eval.evaluator.course)
        for name in ("successes", "falls_per_robot", "mean_progress_m"):
            assert entry[name] == pytest.approx(want[name], rel=1e-6), name
    progress = [s["mean_progress_m"] for s in row["per_seed"]]
    assert abs(progress[0] - progress[1]) > 0.01  # two policies, not one evaluated twice
    falls = [s["falls_per_robot"] for s in row["per_seed"]]
    assert row["falls_per_robot"] == pytest.approx(sum(falls) / 2)  # pooled
