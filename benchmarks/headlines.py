"""The README's headline tables: the last committed row of each kind the README shows.

Each table takes, per line, the last row that matches its selector, so appending a newer row of
the same kind (same names, sizes and device class) replaces the older one.
"""

from __future__ import annotations

from benchmarks import result_rows
from benchmarks.result_rows import Data, Row


def _env_headline(rows: list[Row]) -> list[str]:
    # Rows named iter1 ran today's default solver budget before it became the default.
    where = dict(
        name="a1_parkour", variant=("default", "iter1"), num_contacts=16, row=result_rows.is_gpu
    )
    ours = result_rows.select(rows, dict(where, num_envs=8192), "the A1 env on a GPU")
    peer = result_rows.select(
        rows, dict(name="playground_go1_rough", **result_rows.same_call(ours)), "its peer"
    )
    picked = [
        dict(ours, label=f"A1 parkour, {ours['obs_size']}-value observation"),
        dict(peer, label="Playground Go1JoystickRoughTerrain, impl=jax"),
    ]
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
        "heightfield; both rows of one device call):"
    )
    return [caption, "", *result_rows.plain(picked, cols)]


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
        result_rows.select(rows, dict(name="learning_check", config=c), f"learning of {c}")
        for c in ("baseline_modified", "moe_dense")
    ]
    levels = ("terrain_level_first", "terrain_level_min", "terrain_level_last")
    cols = [
        result_rows.col("config", "config"),
        ("GPU", result_rows.device),
        result_rows.col("envs", "num_envs"),
        ("grid", lambda r: " x ".join(map(str, r["grid"]))),
        result_rows.col("training", "train_wall_s", 0, " s"),
        result_rows.col("iterations", "iterations"),
        ("terrain level: start → lowest → end", lambda r: " → ".join(str(r[k]) for k in levels)),
        ("first iteration at level 3", lambda r: result_rows.first_iteration_at(r, 3.0)),
    ]
    together = result_rows.same_call(picked[0]) == result_rows.same_call(picked[1])
    caption = (
        "**Learning** ("
        + ("both side by side in one device call; " if together else "")
        + "mean terrain level of levels 0-9, where 6 is the curriculum's ceiling):"
    )
    return [caption, "", *result_rows.plain(picked, cols)]


def _rocky_headline(rows: list[Row]) -> list[str]:
    picked = [
        result_rows.select(
            rows,
            dict(protocol="statistical", config=c, rock_height_m=None, row=result_rows.is_gpu),
            f"the rocky field of {c}",
        )
        for c in ("baseline_modified", "moe_dense")
    ]
    cols = [
        result_rows.col("config", "config"),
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
        *_learning_headline(data["learning_h200.jsonl"]),
        "",
        *_rocky_headline(data["rocky_field.jsonl"]),
    ]
