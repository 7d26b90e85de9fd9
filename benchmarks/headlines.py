"""The README's headline tables: the last committed row of each kind the README shows.

Each table takes, per line, the last row that matches its selector, so appending a newer row of
the same kind (same names, sizes and device class) replaces the older one.
"""

from __future__ import annotations

from benchmarks import result_rows
from benchmarks.result_rows import Data, Row
from envs import tiles


def _env_headline(rows: list[Row]) -> list[str]:
    # Rows named iter1 ran today's default solver budget before it became the default.
    where = dict(
        name="a1_parkour", variant=("default", "iter1"), num_contacts=16, row=result_rows.is_gpu
    )
    ours = _prefer_original(rows, dict(where, num_envs=8192), "the A1 env on a GPU")
    call = result_rows.same_call(ours)
    peer = result_rows.select(rows, dict(name="playground_go1_rough", **call), "its peer")
    picked = [ours, *_feet_and_trunk_beside(rows, ours, dict(name="a1_parkour", num_envs=8192))]
    picked = [dict(r, label=f"A1 parkour, {result_rows.robot_label(r)}") for r in picked]
    picked.append(dict(peer, label="Playground Go1JoystickRoughTerrain, impl=jax"))
    cols = [
        ("env", lambda r: r["label"]),
        ("GPU", result_rows.device),
        result_rows.col("env steps/s", "env_steps_per_s"),
        result_rows.col("physics steps/s", "physics_steps_per_s"),
        result_rows.col("compile", "compile_s", 1, " s"),
    ]
    hx, hy = ours["hfield"]
    caption = (
        f"**Env speed** (random actions, {ours['num_envs']:,} envs; ours on one {hx} x {hy} "
        f"heightfield with a {ours['obs_size']}-value observation; the rows of one device call):"
    )
    return [caption, "", *result_rows.plain(picked, cols)]


def _prefer_original(rows: list[Row], where: dict, what: str) -> Row:
    """The last row of ``where`` of the original's collision set, else of any robot."""
    own = where.get("row", lambda r: True)
    original = dict(where, row=lambda r: own(r) and result_rows.is_original_robot(r))
    try:
        return result_rows.select(rows, original, what)
    except LookupError:
        return result_rows.select(rows, where, what)


def _feet_and_trunk_beside(rows: list[Row], ref: Row, where: dict) -> list[Row]:
    """The feet-and-trunk robot's row of ``ref``'s call, beside a row of the original's."""
    if not result_rows.is_original_robot(ref):
        return []
    beside = dict(where, **result_rows.same_call(ref))
    beside["row"] = lambda r: result_rows.robot_of(r) == result_rows.FEET_AND_TRUNK
    try:
        return [result_rows.select(rows, beside, "the feet-and-trunk robot beside")]
    except LookupError:
        return []


def _train_headline(rows: list[Row]) -> list[str]:
    picked = []
    for envs in (8192, 2048):
        for config in ("baseline_modified", "moe_dense"):
            what = f"{config} training at {envs} envs on a GPU"
            where = dict(
                name="a1_parkour_train", config=config, num_envs=envs, row=result_rows.is_gpu
            )
            r = result_rows.select(rows, where, what)
            raw = result_rows.select(
                rows, dict(name="a1_parkour", num_envs=envs, **result_rows.same_call(r)), what
            )
            picked.append(dict(r, ratio=r["env_steps_per_s"] / raw["env_steps_per_s"]))
    cols = [
        result_rows.col("config", "config"),
        ("robot", result_rows.robot_label),
        ("GPU", result_rows.device),
        result_rows.col("envs", "num_envs"),
        result_rows.col("env steps/s", "env_steps_per_s"),
        result_rows.col("iteration", "iteration_s", 3, " s"),
        ("of the raw env's", lambda r: f"{r['ratio']:.2f}x"),
    ]
    caption = (
        f"**Training speed** (rollouts of {picked[0]['unroll']} steps and the PPO update, "
        "compile excluded; each beside the raw env in its device call):"
    )
    return [caption, "", *result_rows.plain(picked, cols)]


def _learning_headline(rows: list[Row]) -> list[str]:
    picked = [
        _prefer_original(rows, dict(name="learning_check", config=c), f"learning of {c}")
        for c in ("baseline_modified", "moe_dense")
    ]
    picked += _feet_and_trunk_beside(
        rows, picked[0], dict(name="learning_check", config="baseline_modified")
    )
    levels = ("terrain_level_first", "terrain_level_min", "terrain_level_last")
    cols = [
        result_rows.col("config", "config"),
        ("robot", result_rows.robot_label),
        ("GPU", result_rows.device),
        result_rows.col("envs", "num_envs"),
        result_rows.col("training", "train_wall_s", 0, " s"),
        result_rows.col("iterations", "iterations"),
        ("terrain level: start → lowest → end", lambda r: " → ".join(str(r[k]) for k in levels)),
        *(
            (f"first iteration at level {k}", lambda r, k=k: result_rows.first_iteration_at(r, k))
            for k in (3, 5)
        ),
    ]
    together = len({tuple(result_rows.same_call(r).values()) for r in picked}) == 1
    caption = (
        "**Learning** ("
        + ("side by side in one device call, sharing its GPU; " if together else "")
        + "mean terrain level of levels 0-9, where 6 is the curriculum's ceiling; minutes of "
        "training, compiles included):"
    )
    return [caption, "", *result_rows.plain(picked, cols)]


def _benchmark_field(heights: list[float] | None) -> bool:
    """The rocky field's own rock heights (older rows wrote none for it), not a scaled field."""
    return heights is None or tuple(heights) == tiles.RockyConfig().height_m


def _rocky_headline(rows: list[Row]) -> list[str]:
    where = dict(protocol="statistical", rock_height_m=_benchmark_field, row=result_rows.is_gpu)
    picked = [
        _prefer_original(rows, dict(where, config=c), f"the rocky field of {c}")
        for c in ("baseline_modified", "moe_dense")
    ]
    picked += _feet_and_trunk_beside(rows, picked[0], dict(where, config="baseline_modified"))
    cols = [
        result_rows.col("config", "config"),
        ("robot", result_rows.robot_label),
        ("GPU", result_rows.device),
        result_rows.col("iteration", "step"),
        result_rows.col("robots", "num_robots"),
        ("success (95% CI)", lambda r: result_rows.ci(r["success_rate"], r["ci95"])),
        ("first try", result_rows.first_try),
        result_rows.col("falls per robot", "falls_per_robot", 2),
    ]
    seeds, limit_s = sum(map(len, picked[0]["field_seeds"])), picked[0]["time_limit_s"]
    caption = (
        "**Rocky-field benchmark** (the unseen field, statistical protocol: robots over "
        f"{seeds} field seeds, {limit_s:.0f} s each):"
    )
    return [caption, "", *result_rows.plain(picked, cols)]


def tables(data: Data) -> list[str]:
    """The README's four tables: env speed, training speed, learning, rocky-field benchmark."""
    return [
        *_env_headline(data["env_throughput.jsonl"]),
        "",
        *_train_headline(data["train_throughput.jsonl"]),
        "",
        *_learning_headline(
            sorted(
                data["learning_h200.jsonl"] + data["learning_h100.jsonl"], key=lambda r: r["date"]
            )
        ),
        "",
        *_rocky_headline(data["rocky_field.jsonl"]),
    ]
