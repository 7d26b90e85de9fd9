"""The README's headline tables: the last committed row of each kind the README shows.

Each table takes, per line, the last row that matches its selector, so appending a newer row of
the same kind (same names, sizes and device class) replaces the older one.
"""

from __future__ import annotations

import contextlib

from benchmarks import result_rows
from benchmarks.result_rows import DEFAULT_DTYPE, Data, Row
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
    own = where.get("row", lambda r: True)
    beside = dict(where, **result_rows.same_call(ref))
    beside["row"] = lambda r: own(r) and result_rows.robot_of(r) == result_rows.FEET_AND_TRUNK
    try:
        return [result_rows.select(rows, beside, "the feet-and-trunk robot beside")]
    except LookupError:
        return []


def _train_headline(rows: list[Row]) -> list[str]:
    """Both configs at 8192 and 2048 envs of one call, each beside the raw env, and Brax PPO on
    Go1 rough by the wall clock: the last call that ran Brax PPO beside the MLP at 8192 envs
    (of the original's robot where it has rows), else the last call of the MLP."""
    where = dict(name="a1_parkour_train", row=result_rows.is_gpu)
    mlp = dict(where, config="baseline_modified", num_envs=8192)
    # the last call that also ran Brax PPO, so that the comparison with it stays in one call
    braxed = {_call(r) for r in rows if r["name"] == "brax_ppo_go1_rough"}
    beside_brax = dict(mlp, row=lambda r: result_rows.is_gpu(r) and _call(r) in braxed)
    try:
        ref = _prefer_original(rows, beside_brax, "training beside Brax on a GPU")
    except LookupError:
        ref = _prefer_original(rows, mlp, "training on a GPU")
    robot = result_rows.robot_of(ref)
    where = dict(
        where, row=lambda r: result_rows.robot_of(r) == robot, **result_rows.same_call(ref)
    )
    picked = []
    for envs in (8192, 2048):
        for config in ("baseline_modified", "moe_dense"):
            what = f"{config} training at {envs} envs on a GPU"
            try:
                r = result_rows.select(rows, dict(where, config=config, num_envs=envs), what)
                raw = result_rows.select(
                    rows, dict(name="a1_parkour", num_envs=envs, **result_rows.same_call(r)), what
                )
            except LookupError:
                continue  # a size the call has no rows of
            picked.append(dict(r, ratio=f"{r['env_steps_per_s'] / raw['env_steps_per_s']:.2f}x"))
    brax = dict(name="brax_ppo_go1_rough", num_envs=8192, **result_rows.same_call(ref))
    with contextlib.suppress(LookupError):
        r = result_rows.select(rows, brax, "Brax PPO")
        picked.append(dict(r, config="Brax PPO, Playground Go1 rough (wall clock)"))
    cols = [
        result_rows.col("config", "config"),
        ("robot", result_rows.robot_label),
        ("GPU", result_rows.device),
        result_rows.col("envs", "num_envs"),
        result_rows.col("env steps/s", "env_steps_per_s"),
        result_rows.col("iteration", "iteration_s", 3, " s"),
        result_rows.col("of the raw env's", "ratio"),
    ]
    caption = (
        f"**Training speed** (rollouts of {ref['unroll']} steps and the PPO update, "
        "compile excluded; each beside the raw env in its device call, Brax PPO with its own "
        "settings in the MLP's):"
    )
    return [caption, "", *result_rows.plain(picked, cols)]


def _learning_headline(rows: list[Row]) -> list[str]:
    """Both configs in the default dtype from the dense MoE's longest call (the last of equals;
    the original's robot where it has rows), so that the two curves shared a GPU and a short
    run (a distillation's teachers) does not displace a long one; the last MLP if that call had
    none."""
    where = dict(name="learning_check", row=lambda r: result_rows.dtype_of(r) == DEFAULT_DTYPE)
    by_length = sorted(rows, key=lambda r: r.get("train_wall_s", 0))  # stable: date order kept
    moe = _prefer_original(by_length, dict(where, config="moe_dense"), "learning of moe_dense")
    mlp = dict(where, config="baseline_modified")
    try:
        mlp_row = _prefer_original(rows, dict(mlp, **result_rows.same_call(moe)), "its MLP")
    except LookupError:
        mlp_row = _prefer_original(rows, mlp, "learning of baseline_modified")
    picked = [mlp_row, moe]
    picked += _feet_and_trunk_beside(rows, picked[0], dict(where, config="baseline_modified"))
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


def _seeds_line(rows: list[Row]) -> str:
    ref = result_rows.select(
        rows, dict(row=result_rows.is_gpu, layout="4x2048", vs_1x8192=_given), "seeds"
    )
    fours = [r for r in rows if r.get("layout") == "4x2048" and _in_call(r, ref)]
    ratios = " and ".join(f"{r['vs_1x8192']:.2f}x ({r['config']})" for r in fours)
    line = f"- `num_seeds`: 4 x 2,048 envs train at {ratios} the env steps/s of 1 x 8,192"
    big = [r for r in rows if r.get("layout") == "16x2048" and _in_call(r, ref)]
    if big and not any(r.get("oom") for r in big):
        line += f"; 16 x 2,048 fit, at {max(r['peak_mem_gb'] for r in big):.1f} GB peak at most"
    return f"{line} ({result_rows.device(ref)})."


def _seeds_learning_line(rows: list[Row]) -> str:
    """The last call's 4-seed learning check: each config's mean terrain level with its band at
    the last iteration that every run of the call logged."""
    ref = result_rows.select(rows, dict(name="learning_check_seeds", row=result_rows.is_gpu), "")
    runs = [r for r in rows if r["name"] == "learning_check_seeds" and _in_call(r, ref)]
    at = max(set.intersection(*(set(r["curve"]["iteration"]) for r in runs)))

    def level(r: Row) -> str:
        band = r["curve"]["terrain_level"]
        i = r["curve"]["iteration"].index(at)
        return f"{r['config']} {band['mean'][i]:.2f} ({band['low'][i]:.2f}–{band['high'][i]:.2f})"

    reached = ", ".join(f"{r['config']} {r['iterations']:,} in {r['train_wall_s']} s" for r in runs)
    return (
        f"- learning over {ref['num_seeds']} seeds of {ref['num_envs']:,} envs each, the configs "
        f"side by side: mean terrain level (95% band over seeds) at iteration {at}, "
        f"{', '.join(map(level, runs))}; iterations reached: {reached} ({result_rows.device(ref)})."
    )


def _phase2_line(rows: list[Row]) -> str:
    student = result_rows.select(
        rows, dict(name="a1_parkour_distill", row=result_rows.is_gpu), "distillation on a GPU"
    )
    call = result_rows.same_call(student)
    where = dict(call, name="a1_parkour_train", config=student["config"])
    teacher = result_rows.select(rows, dict(where, num_envs=student["num_envs"]), "phase 1")
    frames = result_rows.select(rows, dict(call, name="depth_frames"), "depth frames")
    return (
        f"- phase 2: {frames['frames_per_s']:,} depth frames/s at {frames['num_envs']:,} envs; "
        f"a distillation iteration runs {student['env_steps_per_s']:,} env steps/s at "
        f"{student['num_envs']:,} envs, phase 1's training {teacher['env_steps_per_s']:,} "
        f"({result_rows.device(student)})."
    )


def _students_line(rows: list[Row]) -> str:
    """The last GPU call's depth students on the rocky field, each beside its teacher."""
    ref = result_rows.select(rows, dict(policy="student", row=result_rows.is_gpu), "students")
    pairs = []
    for student in (r for r in rows if r.get("policy") == "student" and _in_call(r, ref)):
        teacher = result_rows.select(
            rows,
            dict(result_rows.same_call(ref), policy="teacher", checkpoint=student["checkpoint"]),
            "its teacher",
        )
        pairs.append(
            f"{student['teacher_config']} {result_rows.pct(student['success_rate'])} "
            f"(its teacher, iteration {teacher['teacher_step']:,}: "
            f"{result_rows.pct(teacher['success_rate'])})"
        )
    return (
        f"- depth students after {ref['step']} distillation iterations, rocky-field success of "
        f"{ref['num_robots']:,} robots: {', '.join(pairs)} ({result_rows.device(ref)})."
    )


def _resume_line(rows: list[Row]) -> str:
    ref = result_rows.select(rows, dict(row=result_rows.is_gpu), "resume on a GPU")
    plain = result_rows.select(rows, dict(result_rows.same_call(ref), xla_flags=None), "no flags")
    det = result_rows.select(rows, dict(result_rows.same_call(ref), xla_flags=_given), "flags")
    same = "bitwise equal" if det["bitwise_equal"] else "not bitwise equal"
    return (
        f"- resume: the resumed iteration is {same} under `{det['xla_flags']}`; without it, "
        f"params differ by up to {plain['max_abs_param_diff']:.2g} ({result_rows.device(ref)})."
    )


def _gpu_lines(data: Data) -> list[str]:
    """A line each for num_seeds layouts, the seeds' learning check, phase 2 and resume, from
    their last GPU call."""
    seeds_learning = sorted(
        (r for name, rows in data.items() if name.endswith("_seeds.jsonl") for r in rows),
        key=lambda r: r["date"],
    )
    lines = []
    for line, rows in (
        (_seeds_line, data.get("seeds_throughput.jsonl", [])),
        (_seeds_learning_line, seeds_learning),
        (_phase2_line, data.get("depth_throughput.jsonl", [])),
        (_students_line, data.get("rocky_field.jsonl", [])),
        (_resume_line, data.get("resume_check.jsonl", [])),
    ):
        with contextlib.suppress(LookupError):
            lines.append(line(rows))
    return ["", "**Seeds, students and resume on a GPU:**", "", *lines] if lines else []


def _given(v) -> bool:
    return v is not None


def _call(r: Row) -> tuple:
    return tuple(result_rows.same_call(r).values())


def _in_call(r: Row, ref: Row) -> bool:
    return all(r.get(k) == v for k, v in result_rows.same_call(ref).items())


def tables(data: Data) -> list[str]:
    """The README's four tables (env speed, training speed, learning, rocky-field benchmark)
    and the GPU lines of seeds, phase 2 and resume."""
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
        *_gpu_lines(data),
    ]
