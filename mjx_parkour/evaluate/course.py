"""The evaluation course and its scanned rollout: lanes on rocky or training tiles, and scoring.

``build_course`` generates the tiles (``terrain.rocky_field`` or the run's training grid),
spreads the robots over them in lanes and builds the env on a 1 x R lane grid. ``run_course``
runs every robot on its lane in one ``lax.scan`` with resets after falls and exits, scoring each
control step with ``tally_step``; ``score_trajectory`` rescores a recorded trajectory with the
same rules. The policy is a function of the observation (a trained teacher) or a
``StatefulPolicy`` with per-robot memory (the depth student, ``student_eval.course_policy``).
The protocols (robots, limits, fields) are in ``mjx_parkour.evaluate.evaluate``.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import env_config, parkour_env, terrain, tiles

log = logging.getLogger(__name__)

BENCHMARKS = ("rocky_field", "training_terrains")
PolicyFn = Callable[[jax.Array], jax.Array]  # obs [R, O] -> action [R, 12]


@dataclasses.dataclass(frozen=True, eq=False)
class StatefulPolicy:
    """A policy with memory for ``run_course``; hashable by identity (a static jit argument).

    Attributes:
        init: (key, env state [R]) -> the policy state before the first step.
        step: (policy state, env state [R]) -> (action [R, 12], policy state).
        reset: (policy state, restart [R] bool) -> policy state, after the course has sent the
            ``restart`` robots back to their starts (the env states are the new episodes').
        view: policy state -> what ``record`` keeps of it every step; None keeps nothing.
    """

    init: Callable[[jax.Array, parkour_env.EnvState], Any]
    step: Callable[[Any, parkour_env.EnvState], tuple[jax.Array, Any]]
    reset: Callable[[Any, jax.Array], Any]
    view: Callable[[Any], Any] | None = None


def stateless(policy_fn: PolicyFn) -> StatefulPolicy:
    """``policy_fn`` as a StatefulPolicy whose state is None."""
    return StatefulPolicy(
        init=lambda key, env_state: None,
        step=lambda state, env_state: (policy_fn(env_state.obs), state),
        reset=lambda state, restart: state,
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class CourseConfig:
    """Which course the robots run and how success is scored.

    Attributes:
        benchmark: "rocky_field" or "training_terrains" (the run's own training grid).
        field_seeds: rows x cols rocky tile seeds (rocky_field only).
        rocky: rock parameters of the field.
        lane_span_m: lateral spread of the lanes on one tile, centred on its centre line.
        goal_radius_m: success radius around the final goal; 0 scores only the env's waypoints.
    """

    benchmark: str = "rocky_field"
    field_seeds: tuple[tuple[int, ...], ...] = ((0,),)
    rocky: tiles.RockyConfig = tiles.RockyConfig()
    lane_span_m: float = 2.0
    goal_radius_m: float = 0.3

    def validate(self, tile_width_m: float) -> CourseConfig:
        """Returns self, or raises ValueError naming the bad field."""
        if self.benchmark not in BENCHMARKS:
            raise ValueError(f"benchmark must be one of {BENCHMARKS}, got {self.benchmark!r}")
        if not 0 <= self.lane_span_m < tile_width_m:
            raise ValueError(f"lane_span_m must be in [0, {tile_width_m}), got {self.lane_span_m}")
        if self.goal_radius_m < 0:
            raise ValueError(f"goal_radius_m must be >= 0, got {self.goal_radius_m}")
        return self


@dataclasses.dataclass(frozen=True, kw_only=True)
class Benchmark:
    """One evaluation: the benchmark and protocol, robots, time limit, checkpoint step and key.

    Attributes:
        benchmark: rocky_field (unseen) or training_terrains (the run's training grid).
        protocol: report (10 robots on one field) or statistical (1024 robots on 32 fields).
        num_robots: robots; none takes the protocol's.
        time_limit_s: seconds each robot has; none takes the protocol's.
        step: the checkpoint step; none takes the newest complete one.
        seed: PRNG seed of the robots' joint noise and velocity commands.
        field_seed: the first rocky field's seed (the others follow it).
        rock_height_scale: multiplies every rock's peak height (rocky_field only).
    """

    benchmark: str = "rocky_field"
    protocol: str = "report"
    num_robots: int | None = None
    time_limit_s: float | None = None
    step: int | None = None
    seed: int = 0
    field_seed: int = 0
    rock_height_scale: float = 1.0

    def row(self, course: CourseConfig, time_limit_s: float) -> dict[str, Any]:
        """The keys of a result row that say what was run."""
        rocky = self.benchmark == "rocky_field"
        return {
            "benchmark": self.benchmark,
            "protocol": self.protocol,
            "time_limit_s": time_limit_s,
            "field_seeds": course.field_seeds if rocky else None,
            "rock_height_m": course.rocky.height_m if rocky else None,
            "goal_radius_m": course.goal_radius_m,
            "seed": self.seed,
        }


@struct.dataclass
class Lanes:
    """Per-robot course geometry, world frame."""

    start_xy: jax.Array  # [R, 2]
    goal_xy: jax.Array  # [R, 2] final goal
    y_bounds: jax.Array  # [R, 2] lateral extent of the robot's tile


@struct.dataclass
class Outcome:
    """Per-robot result of one evaluation (also the running tally inside the scan)."""

    success: jax.Array  # [R] bool: reached the goal within the limit
    time_to_goal_s: jax.Array  # [R] float32 from the first start, falls included; inf if not
    falls: jax.Array  # [R] int32
    exits: jax.Array  # [R] int32, left the tile sideways
    progress_m: jax.Array  # [R] float32, best distance along the lane, in [0, lane length]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Scoring:
    """Static scoring constants: goal radius, control period and the limit in control steps."""

    goal_radius_m: float
    ctrl_dt: float
    limit_steps: int


def limit_steps(time_limit_s: float, ctrl_dt: float) -> int:
    """Control steps that fit in the limit: a step k counts when k * ctrl_dt <= time_limit_s."""
    return int(math.floor(time_limit_s / ctrl_dt + 1e-6))


def timed_runs(
    run: Any, arg_sets: Sequence[tuple], num_robots: int, steps: int, label: str
) -> tuple[list[Outcome], dict[str, Any]]:
    """Compiles the jitted ``run`` ahead of time on the first argument set (so that a row tells
    compile from run time), runs every set and returns their outcomes and the row's timing
    fields; logs when it compiles and when it runs, so a cut run shows where it was.

    Args:
        run: a jitted rollout returning (Outcome, record).
        arg_sets: its arguments, one tuple per run (a seed's params each, or one).
        num_robots, steps: robots and control steps of one run.
        label: names the policy in the log lines.
    """
    log.info("%s: compiling the course's rollout", label)
    t0 = time.perf_counter()
    compiled = run.lower(*arg_sets[0]).compile()
    t1 = time.perf_counter()
    robots = num_robots * len(arg_sets)
    log.info("%s: compiled in %.0f s; running %d robots x %d steps", label, t1 - t0, robots, steps)
    outcomes = [jax.block_until_ready(compiled(*args)[0]) for args in arg_sets]
    t2 = time.perf_counter()
    return outcomes, {
        "compile_s": t1 - t0,
        "run_s": t2 - t1,  # all robots (of every set), the whole time limit, after compile
        "wall_s": t2 - t0,
        "policy_steps": steps,
        "robot_steps_per_s": robots * steps / (t2 - t1),
        "device": str(jax.devices()[0].device_kind),
    }


def init_outcome(num_robots: int) -> Outcome:
    return Outcome(
        success=jnp.zeros(num_robots, bool),
        time_to_goal_s=jnp.full(num_robots, jnp.inf, jnp.float32),
        falls=jnp.zeros(num_robots, jnp.int32),
        exits=jnp.zeros(num_robots, jnp.int32),
        progress_m=jnp.zeros(num_robots, jnp.float32),
    )


def tally_step(
    tally: Outcome,
    step: jax.Array,
    base_xy: jax.Array,
    terminated: jax.Array,
    last_waypoint: jax.Array,
    lanes: Lanes,
    scoring: Scoring,
) -> tuple[Outcome, jax.Array]:
    """Scores one control step of every robot.

    Args:
        tally: the outcome so far.
        step: [] int32, 1-based control step just taken (time = step * ctrl_dt).
        base_xy: [R, 2] base position after the step.
        terminated: [R] bool, the env's fall flag of the step.
        last_waypoint: [R] bool, the env's waypoint logic has passed the last waypoint.
        lanes: course geometry.
        scoring: goal radius and limit.
    Returns:
        (updated tally, [R] bool restart: the attempt ended in a fall or an exit).
    """
    active = ~tally.success & (step <= scoring.limit_steps)
    along = lanes.goal_xy - lanes.start_xy
    length = jnp.linalg.norm(along, axis=-1)
    progress = jnp.clip(jnp.sum((base_xy - lanes.start_xy) * along, -1) / length, 0.0, length)
    y = base_xy[:, 1]
    exited = ((y < lanes.y_bounds[:, 0]) | (y > lanes.y_bounds[:, 1])) & ~terminated
    near = jnp.linalg.norm(base_xy - lanes.goal_xy, axis=-1) < scoring.goal_radius_m
    upright = active & ~terminated & ~exited
    hit = upright & (near | last_waypoint)
    new = Outcome(
        success=tally.success | hit,
        time_to_goal_s=jnp.where(hit, step * scoring.ctrl_dt, tally.time_to_goal_s),
        falls=tally.falls + (active & terminated).astype(jnp.int32),
        exits=tally.exits + (active & exited).astype(jnp.int32),
        progress_m=jnp.where(upright, jnp.maximum(progress, tally.progress_m), tally.progress_m),
    )
    return new, active & (terminated | exited)


def score_trajectory(
    base_xy: jax.Array,
    terminated: jax.Array,
    last_waypoint: jax.Array,
    lanes: Lanes,
    scoring: Scoring,
) -> Outcome:
    """Scores a recorded trajectory with the rules of the rollout (no resets are simulated).

    Args:
        base_xy: [T, R, 2]; row t is the state after control step t + 1.
        terminated, last_waypoint: [T, R] bool.
        lanes, scoring: as in ``tally_step``.
    Returns:
        The Outcome.
    """

    def body(tally, inputs):
        step, xy, term, last = inputs
        return tally_step(tally, step, xy, term, last, lanes, scoring)[0], None

    steps = jnp.arange(1, base_xy.shape[0] + 1, dtype=jnp.int32)
    inputs = (steps, base_xy, terminated, last_waypoint)
    return jax.lax.scan(body, init_outcome(base_xy.shape[1]), inputs)[0]


def _tree_where(mask: jax.Array, a: Any, b: Any) -> Any:
    return jax.vmap(lambda m, x, y: jax.tree.map(lambda u, v: jnp.where(m, u, v), x, y))(mask, a, b)


def _lane_reset(env: parkour_env.ParkourEnv, delay_on: bool) -> Callable[..., Any]:
    """(key, level, col) -> a new episode on nominal physics, the action delay on or off."""
    if delay_on:
        return lambda key, level, col: env.reset_to(key, level, col, 0.0, 1.0)
    return env.reset_to


def run_course(
    env: parkour_env.ParkourEnv,
    lanes: Lanes,
    policy: PolicyFn | StatefulPolicy,
    key: jax.Array,
    scoring: Scoring,
    record: bool = False,
    delay_on: bool = False,
) -> tuple[Outcome, Any]:
    """Runs every robot on its lane for ``scoring.limit_steps`` control steps in one scan.

    Robot r starts at lane r (the env grid's tile (0, r)); a fall or exit resets it there, and a
    robot that has reached the goal is frozen. A StatefulPolicy acts on its own state, which
    ``policy.reset`` is told of every restart; a frozen robot's policy state is not frozen (its
    actions are discarded). Pure; jit it with env, policy, scoring, record and delay_on fixed.

    Args:
        env: env on a lane grid with one (0, r) entry per robot.
        lanes: [R] course geometry matching the env's lanes.
        policy: obs [R, O] -> action [R, 12], or a StatefulPolicy.
        key: PRNG key (joint noise and velocity commands of every attempt); the policy's init
            gets ``fold_in(key, 1)``, so a policy with state sees the same robots as one without.
        scoring: goal radius, control period and limit.
        record: also return the joint positions (and the policy's view) of every step.
        delay_on: every attempt with the one-step action delay (physics DR stays off).
    Returns:
        (Outcome, record): None unless ``record``; else qpos [T, R, nq] in world coordinates,
        time-major, row t after control step t + 1, or (qpos, views [T, ...]) for a policy
        with a view (row t: its state as it acted at control step t + 1).
    """
    if not isinstance(policy, StatefulPolicy):
        policy = stateless(policy)
    reset = _lane_reset(env, delay_on)
    num_robots = lanes.start_xy.shape[0]
    cols = jnp.arange(num_robots, dtype=jnp.int32)
    rows = jnp.zeros(num_robots, jnp.int32)
    state = jax.vmap(reset)(jax.random.split(key, num_robots), rows, cols)
    policy_state = policy.init(jax.random.fold_in(key, 1), state)

    def body(carry, step):
        state, policy_state, tally = carry
        action, policy_state = policy.step(policy_state, state)
        stepped = jax.vmap(env.step)(state, action)
        last_waypoint = stepped.goal_idx >= env.num_goals
        world = jax.vmap(env.world_qpos)(stepped)
        new_tally, restart = tally_step(
            tally, step, world[:, :2], stepped.terminated, last_waypoint, lanes, scoring
        )
        keys = jax.vmap(jax.random.split)(stepped.key)
        stepped = stepped.replace(key=keys[:, 0])
        fresh = jax.vmap(reset)(keys[:, 1], stepped.level, stepped.col)
        nxt = _tree_where(tally.success, state, _tree_where(restart, fresh, stepped))
        views = None
        if record:
            views = jax.vmap(env.world_qpos)(nxt)
            if policy.view is not None:
                views = (views, policy.view(policy_state))
        policy_state = policy.reset(policy_state, restart)
        return (nxt, policy_state, new_tally), views

    steps = jnp.arange(1, scoring.limit_steps + 1, dtype=jnp.int32)
    carry = (state, policy_state, init_outcome(num_robots))
    (_, _, outcome), recorded = jax.lax.scan(body, carry, steps)
    return outcome, recorded


@dataclasses.dataclass(frozen=True, eq=False)
class Course:
    """A course ready to run: the env on a lane grid and each robot's lane."""

    env: parkour_env.ParkourEnv  # on `grid`, episode_length_s = the time limit
    tiles: terrain.TerrainGrid  # the course as generated (rocky tiles or the training grid)
    lanes: Lanes  # [R]
    tile_ij: np.ndarray  # [R, 2] int (row, col) of each robot's tile
    offsets_m: np.ndarray  # [R] lateral offset of each lane from its tile's centre line


def course_tiles(course: CourseConfig, terrain_cfg: terrain.TerrainConfig) -> terrain.TerrainGrid:
    """The rocky field of ``course.field_seeds`` or the training grid of ``terrain_cfg``."""
    if course.benchmark == "training_terrains":
        return terrain.build_grid(terrain_cfg)
    return terrain.rocky_field(course.field_seeds, terrain_cfg, rocky=course.rocky)


def lane_grid(
    tiles: terrain.TerrainGrid, tile_ij: np.ndarray, offsets_m: np.ndarray
) -> terrain.TerrainGrid:
    """The tiles' heightfield with one (0, r) entry per lane: origin and goals shifted sideways.

    Args:
        tiles: the course.
        tile_ij: [R, 2] tile of each lane.
        offsets_m: [R] lateral offsets.
    Returns:
        A TerrainGrid of 1 x R lanes (is_flat and the type name follow each lane's tile).
    """
    i, j = tile_ij[:, 0], tile_ij[:, 1]
    shift = np.stack([np.zeros_like(offsets_m), offsets_m], -1).astype(np.float32)
    extent = None if tiles.field_extent_m is None else tiles.field_extent_m[i, j][None]
    return terrain.TerrainGrid(
        heights_m=tiles.heights_m,
        edge_mask=tiles.edge_mask,
        goals_xy=(tiles.goals_xy[i, j] + shift[:, None])[None],
        origins=(tiles.origins[i, j] + np.pad(shift, ((0, 0), (0, 1))))[None],
        col_types=tiles.col_types[j],
        difficulty=tiles.difficulty[i, j][None],
        cfg=dataclasses.replace(tiles.cfg, num_rows=1, num_cols=len(offsets_m)),
        field_extent_m=extent,
    )


@functools.lru_cache(maxsize=4)
def build_course(
    env_cfg: env_config.EnvConfig, course: CourseConfig, num_robots: int, time_limit_s: float
) -> Course:
    """Generates the course, spreads num_robots over its tiles and lanes, builds the env.

    Cached: the same arguments return the same Course (and env) in one process.
    """
    if num_robots < 1:
        raise ValueError(f"num_robots must be >= 1, got {num_robots}")
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0, got {time_limit_s}")
    course.validate(env_cfg.terrain.tile_width_m)
    tiles = course_tiles(course, env_cfg.terrain)
    rows, cols = tiles.origins.shape[:2]
    robot = np.arange(num_robots)
    tile, lane = robot % (rows * cols), robot // (rows * cols)
    per_tile = -(-num_robots // (rows * cols))
    spread = np.linspace(-0.5, 0.5, per_tile) if per_tile > 1 else np.zeros(1)
    offsets = (spread * course.lane_span_m)[lane]
    tile_ij = np.stack([tile // cols, tile % cols], -1)
    grid = lane_grid(tiles, tile_ij, offsets)
    width = tiles.cfg.tile_width_m
    cfg = dataclasses.replace(
        env_cfg,
        num_envs=num_robots,
        terrain=grid.cfg,
        episode_length_s=float(time_limit_s),
        curriculum=False,
    )
    lanes = Lanes(
        start_xy=jnp.asarray(grid.origins[0, :, :2]),
        goal_xy=jnp.asarray(grid.final_goals[0]),
        y_bounds=jnp.asarray(np.stack([tile_ij[:, 1], tile_ij[:, 1] + 1], -1) * width, jnp.float32),
    )
    env = parkour_env.ParkourEnv(cfg, grid=grid)
    return Course(env=env, tiles=tiles, lanes=lanes, tile_ij=tile_ij, offsets_m=offsets)
