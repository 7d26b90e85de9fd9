"""Writes docs/benchmarks.md and the README's results tables from benchmarks/results/*.jsonl.

Every figure there is a field of a committed row, or a ratio of two rows of one device call, so
appending rows and running this is the only way the figures change:

  python3 -m benchmarks.make_docs           # rewrites docs/benchmarks.md and README.md's block
  python3 -m benchmarks.make_docs --check   # exits 1 if either differs from what it would write

The README's tables take, for each headline, the last committed row that matches its selector
(`benchmarks/headlines.py`), so a newer row of the same kind replaces the older one there.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from benchmarks import headlines, result_rows
from benchmarks.result_rows import RESULTS, Col, Data, Row

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "benchmarks.md"
README = ROOT / "README.md"
BEGIN = "<!-- results: written by python3 -m benchmarks.make_docs from benchmarks/results -->"
END = "<!-- end of results -->"


def _simple(cols: list[Col]) -> Callable[[list[Row]], list[str]]:
    def section(rows: list[Row]) -> list[str]:
        notes = result_rows.Notes()
        return result_rows.call_table(rows, cols, notes) + notes.lines()

    return section


_ENV_COLS = [
    result_rows.col("env", "name"),
    ("variant", lambda r: r.get("variant", "")),
    ("robot", result_rows.robot_label),
    result_rows.col("envs", "num_envs"),
    result_rows.col("contacts", "num_contacts"),
    result_rows.col("env steps/s", "env_steps_per_s"),
    result_rows.col("physics steps/s", "physics_steps_per_s"),
    result_rows.col("compile s", "compile_s", 1),
]
_TRAIN_COLS = [
    result_rows.col("run", "name"),
    ("config", lambda r: r.get("config") or ""),
    ("robot", result_rows.robot_label),
    result_rows.col("envs", "num_envs"),
    result_rows.col("env steps/s", "env_steps_per_s"),
    result_rows.col("iteration s", "iteration_s", 3),
    result_rows.col("compile s", "compile_s", 1),
]


def _flags(r: Row) -> str:
    return r.get("xla_flags", "")


def _xla_train_section(rows: list[Row]) -> list[str]:
    """Each row beside the raw env under its flags, and beside itself without flags, in one call."""

    def ratio(r: Row, name: str, flags: str | None, config: str | None) -> str:
        """r's env steps/s over those of its call's row of this run name, flags and config."""
        where = dict(result_rows.same_call(r), num_envs=r["num_envs"], name=name)
        try:
            q = result_rows.select(rows, dict(where, xla_flags=flags, config=config), "a baseline")
        except LookupError:
            return "–"
        return f"{r['env_steps_per_s'] / q['env_steps_per_s']:.2f}x"

    cols = [
        ("XLA flags", lambda r: f"`{_flags(r)}`" if _flags(r) else "none"),
        *_TRAIN_COLS,
        ("of the raw env's", lambda r: ratio(r, "a1_parkour", r.get("xla_flags"), None)),
        ("of its rate without flags", lambda r: ratio(r, r["name"], None, r.get("config"))),
    ]
    notes = result_rows.Notes()
    return result_rows.call_table(rows, cols, notes) + notes.lines()


_UPDATE_TIME_COLS = [
    result_rows.col("config", "config"),
    result_rows.col("envs", "num_envs"),
    ("precision or part", lambda r: r.get("precision") or r.get("part") or ""),
    ("XLA flags", lambda r: f"`{_flags(r)}`" if _flags(r) else ""),
    result_rows.col("update s", "update_s", 4),
    (
        "minibatch step ms",
        lambda r: result_rows.fmt(r.get("minibatch_step_ms") or r.get("part_ms"), 3),
    ),
    result_rows.col("process peak GB", "peak_mem_gb", 2),  # the process's peak so far
    result_rows.col("compile s", "compile_s", 1),
]
_UPDATE_COUNT_COLS = [
    result_rows.col("config", "config"),
    result_rows.col("envs", "num_envs"),
    ("part", lambda r: r.get("part") or "whole step"),
    result_rows.col("GFLOP", "minibatch_step_gflop", 1),
    result_rows.col("GB accessed", "minibatch_step_gb_accessed", 3),
    result_rows.col("update TFLOP", "update_tflop", 3),
    result_rows.col("MFLOP per sample", "mflop_per_sample", 3),
]
_RESUME_COLS = [
    result_rows.col("config", "config"),
    ("XLA flags", lambda r: r.get("xla_flags") or "none"),
    ("iteration", lambda r: f"{r['compared_iteration']} after resume at {r['resumed_at']}"),
    result_rows.col("bitwise equal", "bitwise_equal"),
    ("max param diff", lambda r: f"{r['max_abs_param_diff']:.2g}"),
    ("max metric diff", lambda r: f"{r['max_abs_metric_diff']:.2g}"),
    ("worst metric", lambda r: r.get("worst_metric") or ""),
]


def _march_unroll(r: dict) -> int | str:
    """Phase 1's training rows of the depth file carry the rollout's unroll, not the march's; the
    distillation rows from before they carried it marched 1 step (the default then)."""
    if r["name"] == "depth_frames":
        return r["unroll"]
    return r.get("unroll", 1) if r["name"] == "a1_parkour_distill" else ""


_DEPTH_COLS = [
    result_rows.col("run", "name"),
    ("config", lambda r: r.get("config") or ""),
    result_rows.col("envs", "num_envs"),
    ("march unroll", _march_unroll),
    result_rows.col("frames/s", "frames_per_s"),
    result_rows.col("env steps/s", "env_steps_per_s"),
    result_rows.col("compile s", "compile_s", 1),
    # the process's peak so far: a row after a larger one of its process shows that one's
    result_rows.col("process peak GB", "peak_mem_gb", 2),
]
_SEEDS_COLS = [
    result_rows.col("config", "config"),
    ("seeds x envs", lambda r: r.get("layout", "")),
    (
        "env steps/s",
        lambda r: (
            result_rows.fmt(r.get("env_steps_per_s"))
            if "error" not in r
            else ("out of memory" if r.get("oom") else "failed")
        ),
    ),
    ("vs 1x8192", lambda r: result_rows.fmt(r.get("vs_1x8192"), 2)),
    result_rows.col("peak GB", "peak_mem_gb", 1),
    result_rows.col("program GB", "program_mem_gb", 1),
    result_rows.col("compile s", "compile_s", 1),
]
_CONTACT_COLS = [
    ("collider", lambda r: r.get("terrain_collider", r.get("sphere_collider", "mjx"))),
    result_rows.col("actions", "actions"),
    ("foot touching", lambda r: result_rows.pct(r["foot"]["touching_fraction"])),
    (
        "foot slots when touching",
        lambda r: result_rows.fmt(r["foot"]["active_slots_when_touching"], 2),
    ),
    (
        "solver iterations",
        lambda r: (
            "{}/{}".format(r["solver_iterations"], r["ls_iterations"])
            if "solver_iterations" in r
            else ""
        ),
    ),
    ("trunk touching", lambda r: result_rows.pct(r["trunk"]["touching_fraction"])),
    (
        "thigh, calf touching",
        lambda r: ", ".join(
            result_rows.pct(r[k]["touching_fraction"], 2) if k in r else "–"
            for k in ("thigh", "calf")
        ),
    ),
    (
        "collision term per step",
        lambda r: result_rows.fmt(r.get("collision_reward_per_step"), 4),
    ),
    result_rows.col("active slots per step", "active_contacts_per_env_step", 2),
    result_rows.col("most at once", "active_contacts_max"),
    (
        "steps with more than",
        lambda r: ", ".join(
            f">{k}: {result_rows.pct(v, 2)}" for k, v in r.get("env_steps_over", {}).items()
        ),
    ),
]
_SOLVER_COLS = [
    result_rows.col("Newton iterations", "solver_iterations"),
    result_rows.col("line-search steps", "ls_iterations"),
    result_rows.col("reference", "reference"),
    result_rows.col("base gap, mean at end", "base_gap_mean_end_m", 4, " m"),
    result_rows.col("base gap, max", "base_gap_max_m", 4, " m"),
    result_rows.col("mean penetration", "mean_penetration_m", 5, " m"),
]


def _policy(r: Row) -> str:
    """The config, and for a distillation's rows which of its policies ran: the depth student
    or its teacher (of the teacher's config)."""
    if r.get("policy") == "teacher":
        return f"{r['config']}: its teacher ({r['teacher_config']})"
    return f"{r['config']}: the student" if r.get("policy") == "student" else r["config"]


_EVAL_COLS = [
    ("config", _policy),
    ("robot", result_rows.robot_label),
    # a teacher's row carries the student's step beside the teacher's own
    (
        "iteration",
        lambda r: result_rows.fmt(
            r.get("teacher_step" if r.get("policy") == "teacher" else "step")
        ),
    ),
    ("course, protocol", lambda r: f"{r['benchmark']}, {r['protocol']}"),
    result_rows.col("robots", "num_robots"),
    result_rows.col("limit", "time_limit_s", 0, " s"),
    ("rocks m", lambda r: "–".join(f"{h:.2f}" for h in r.get("rock_height_m") or ()) or "–"),
    ("success (95% CI)", lambda r: result_rows.ci(r["success_rate"], r.get("ci95"))),
    ("first try", result_rows.first_try),
    result_rows.col("falls per robot", "falls_per_robot", 2),
    ("progress m", lambda r: f"{r['mean_progress_m']:.2f} of {r['course_length_m']:.1f}"),
    result_rows.col("run s", "run_s", 1),
]


def _recovered(r: Row) -> str:
    points = result_rows.level_curve(r)
    return "–" if not points else "{} ({})".format(*max(points))


_LEARNING_COLS = [
    ("config", result_rows.config_label),
    ("robot", result_rows.robot_label),
    result_rows.col("envs", "num_envs"),
    ("grid", lambda r: " x ".join(map(str, r["grid"]))),
    result_rows.col("iterations", "iterations"),
    result_rows.col("env steps", "env_steps"),
    result_rows.col("training s", "train_wall_s"),
    (
        "level start, lowest, end",
        lambda r: ", ".join(
            str(r[k]) for k in ("terrain_level_first", "terrain_level_min", "terrain_level_last")
        ),
    ),
    ("highest after the lowest (iteration)", _recovered),
    *((f"first at {k}", lambda r, k=k: result_rows.first_iteration_at(r, k)) for k in (1, 3, 5)),
    result_rows.col("episode reward at end", "episode_reward_last", 3),
]


_TRACE_TOTAL_COLS = [
    result_rows.col("kernels ms", "device_kernels_ms", 1),
    result_rows.col("device busy ms", "device_busy_ms", 1),
    result_rows.col("traced span ms", "traced_span_ms", 1),
    ("device idle", lambda r: result_rows.pct(r["device_idle_share"])),
]


def _update_section(rows: list[Row]) -> list[str]:
    notes = result_rows.Notes()
    timed = [r for r in rows if r["name"] in ("ppo_update", "ppo_update_part")]
    counted = [r for r in rows if r["name"].endswith("_flops")]
    return [
        "Timings (`ppo_update`: one whole update; `ppo_update_part`: one piece of a minibatch "
        "step, per step):",
        "",
        *result_rows.call_table(timed, _UPDATE_TIME_COLS, notes),
        "",
        "XLA's counts of one minibatch step (compiled, not run):",
        "",
        *result_rows.call_table(counted, _UPDATE_COUNT_COLS, notes),
        *notes.lines(),
    ]


def _trace_section(rows: list[Row]) -> list[str]:
    notes = result_rows.Notes()
    totals = [r for r in rows if r["name"] == "trace_total"]
    out = result_rows.call_table(totals, _TRACE_TOTAL_COLS, notes)
    for name, key in (("kind", "kind"), ("source", "source"), ("instruction", "instruction")):
        part = [r for r in rows if r["name"] == f"trace_by_{name}"]
        cols = [
            (key, lambda r, k=key: f"`{r[k]}`"),
            ("shape", lambda r: r.get("shape", "")),
            result_rows.col("ms", "ms", 3),
            ("share", lambda r: result_rows.pct(r["share"])),
        ]
        out += ["", f"By {key}:", "", *result_rows.call_table(part, cols, notes)] if part else []
    return out + notes.lines()


def _solver_section(rows: list[Row]) -> list[str]:
    notes = result_rows.Notes()
    physics = [r for r in rows if r.get("name") == "solver_check"]
    evals = [r for r in rows if r.get("name") != "solver_check"]
    out = result_rows.call_table(physics, _SOLVER_COLS, notes)
    if evals:
        out += ["", "Policies under another solver budget (evaluation rows):", ""]
        out += result_rows.call_table(evals, _EVAL_COLS, notes)
    return out + notes.lines()


def _by_type(r: Row) -> list[str]:
    """Success % per terrain type and level, with the mean progress % where the row has it."""
    levels = max(len(v["levels"]) for v in r["by_type"].values())
    cells = []
    for name, v in r["by_type"].items():
        progress = v.get("progress") or [None] * len(v["success_rate"])
        cells.append(
            [name]
            + [
                f"{100 * s:.0f}" + ("" if p is None else f" ({100 * p:.0f})")
                for s, p in zip(v["success_rate"], progress, strict=True)
            ]
        )
    caption = (
        f"{r['config']} (iteration {r['step']}, {r['time_limit_s']:.0f} s, "
        f"{result_rows.device(r)}): success % (mean progress % of the course) per type and level"
    )
    return ["", caption, "", *result_rows.table(["type", *map(str, range(levels))], cells)]


def _eval_section(rows: list[Row]) -> list[str]:
    notes = result_rows.Notes()
    out = result_rows.call_table(rows, _EVAL_COLS, notes)
    for r in rows:
        out += _by_type(r) if r.get("by_type") else []
    return out + notes.lines()


def _last_matched(r: Row) -> str:
    last = r["terrain_level_last_matched"]
    low, high = last["ci95"]
    return f"{last['mean']:.2f} ({low:.2f}–{high:.2f}) at {last['iteration']}"


_SEEDS_LEARNING_COLS = [
    ("config", result_rows.config_label),
    result_rows.col("envs a seed", "num_envs"),
    result_rows.col("seeds", "num_seeds"),
    result_rows.col("iterations", "iterations"),
    result_rows.col("training s", "train_wall_s"),
    ("level: mean (95% over seeds) at iteration", _last_matched),
    (
        "level by seed",
        lambda r: ", ".join(f"{x:.2f}" for x in r["terrain_level_last_matched"]["by_seed"]),
    ),
    (
        "first at 3, by seed",
        lambda r: ", ".join(
            str(f["first_iteration_at_level"].get("3") or "–") for f in r["per_seed"].values()
        ),
    ),
]


def _share(key: str) -> Col:
    return key, lambda r: result_rows.fmt(r["diagnostics_at"].get(key), 3)


_DIAGNOSTIC_COLS = [
    result_rows.col("config", "config"),
    ("robot", result_rows.robot_label),
    ("iteration (chunks)", lambda r: "{iteration} ({chunks})".format(**r["diagnostics_at"])),
    ("level", lambda r: result_rows.fmt(r["diagnostics_at"].get("terrain_level"), 2)),
    *(
        _share(k)
        for k in (
            "trunk_contact",
            "thigh_contact",
            "calf_contact",
            "crawl",
            "reward_clipped",
            "base_height_m",
            "end_roll",
            "end_pitch",
            "end_fall",
            "end_timeout",
            "end_goal",
            "promoted",
            "demoted",
        )
    ),
]


def _learning_section(data: Data) -> list[str]:
    out = []
    tables = sorted(n for n in data if n.startswith("learning_") and "_metrics" not in n)
    for name in tables:
        notes = result_rows.Notes()
        stem = name.removesuffix(".jsonl")
        # learning_h100_seeds.* belong to their own table, not to learning_h100's
        others = [t.removesuffix(".jsonl") for t in tables if t != name and t.startswith(stem)]
        extra = [
            f"[{p.name}](../benchmarks/results/{p.name})"
            for p in sorted(RESULTS.glob(f"{stem}*"))
            if p.name != name and not any(p.name.startswith(o) for o in others)
        ]
        out += ["", f"[`{name}`](../benchmarks/results/{name}):", ""]
        seeds = data[name][0]["name"] == "learning_check_seeds"
        cols = _SEEDS_LEARNING_COLS if seeds else _LEARNING_COLS
        out += result_rows.call_table(data[name], cols, notes) + notes.lines()
        diagnosed = [r for r in data[name] if "diagnostics_at" in r]
        if diagnosed:
            notes = result_rows.Notes()
            out += [
                "",
                "Why they climb or stall, near the last iteration all runs of a call logged: the "
                "share of steps with each body group on the terrain, crawling (trunk down, at most "
                "two feet) and a total reward clipped to 0; the base's height; the share of ended "
                "episodes by cause and past the promotion or short of the demotion distance.",
                "",
            ]
            out += result_rows.call_table(diagnosed, _DIAGNOSTIC_COLS, notes) + notes.lines()
        out += ["", f"Curves and per-iteration metrics: {', '.join(extra)}."] if extra else []
    return out


_WARP_TRAIN_COLS = [
    result_rows.col("run", "name"),
    result_rows.col("engine", "impl"),
    result_rows.col("envs", "num_envs"),
    result_rows.col("env steps/s (wall clock)", "env_steps_per_s"),
    result_rows.col("run s", "wall_s", 1),
]


def _warp_peer_section(rows: list[Row]) -> list[str]:
    """The env rows (ours, Go1 under each engine, our physics under each) and Brax's."""
    notes = result_rows.Notes()
    env = [r for r in rows if not r["name"].startswith("brax")]
    brax = [r for r in rows if r["name"].startswith("brax")]
    out = result_rows.call_table(env, _ENV_COLS, notes)
    if brax:
        out += ["", "Brax PPO on Go1 rough under each engine:", ""]
        out += result_rows.call_table(brax, _WARP_TRAIN_COLS, notes)
    return out + notes.lines()


def _warp_check_section(rows: list[Row]) -> list[str]:
    """The hold from the spawn poses, then the probes' depths under each engine."""
    notes = result_rows.Notes()
    holds = [r for r in rows if r["name"] == "warp_check"]
    probes = [r for r in rows if r["name"] == "warp_probe"]
    hold_cols = [
        result_rows.col("envs", "num_envs"),
        result_rows.col("s held", "seconds", 1),
        result_rows.col("base m (MJX)", "base_height_mjx_m", 4),
        result_rows.col("base m (Warp)", "base_height_warp_m", 4),
        result_rows.col("max qpos diff", "max_abs_qpos_diff", 4),
        ("bases within 1 cm", lambda r: result_rows.pct(r["within_1cm"])),
    ]
    depth = lambda key, probe: lambda r: result_rows.fmt(r[key][probe] * 100, 1)  # noqa: E731
    probe_cols = [
        (f"{what} cm ({label})", depth(f"{group}_depth_{engine}_m", probe))
        for probe, group, what in (
            ("knees", "legs", "legs in the bar"),
            ("belly", "trunk", "trunk in the block"),
        )
        for engine, label in (
            ("mjx", "MJX"),
            ("warp", "Warp"),
            ("mjx_no_legs", "MJX, no leg collisions"),
        )
        if probe == "knees" or engine != "mjx_no_legs"
    ] + [
        result_rows.col(f"legs' sideways normal on the bar ({label})", key, 2)
        for key, label in (("legs_normal_y_mjx", "MJX"), ("legs_normal_y_warp", "Warp"))
    ]
    out = result_rows.call_table(holds, hold_cols, notes)
    if probes:
        out += [
            "",
            "The A1 held 0.5 s over `envs.probes`' features: how deep the deepest thigh or calf "
            "point ends inside the bar under the knees (and, the control, where legs do not "
            "collide), the deepest trunk point in the block under the belly (cm; negative: "
            "clear), and the largest sideways component of the normals of leg contacts on the "
            "bar, which runs uniform across (0: pushed straight up).",
            "",
        ]
        out += result_rows.call_table(probes, probe_cols, notes)
    return out + notes.lines()


_SECTIONS: list[tuple[str, str, str, Callable[[list[Row]], list[str]]]] = [
    (
        "env_throughput.jsonl",
        "Env throughput",
        "`benchmarks/env_throughput.py`: env steps per second under random actions, after "
        "compiling, against MuJoCo Playground's Go1JoystickRoughTerrain in the same process. "
        "Variants other than `default` change the physics to profile its cost (see the script).",
        _simple(_ENV_COLS),
    ),
    (
        "env_throughput_ab.jsonl",
        "Env throughput, A/B of envs/",
        "`gpu_call.sh ENV_AB=DIR`: the default env in a copy of the tree whose `envs/` is another "
        "commit's (its commit in the row), beside the rows of `env_throughput.jsonl` of the same "
        "call.",
        _simple(_ENV_COLS),
    ),
    (
        "train_throughput.jsonl",
        "Training throughput",
        "`benchmarks/train_throughput.py`: env steps per second of whole training iterations "
        "(rollout + PPO update), compile excluded, beside the raw env (`a1_parkour`, unroll 24) "
        "and Brax PPO on Go1 rough. Brax's rows before the wall-clock fix carry Brax's own "
        "`training/sps` (see their notes).",
        _simple(_TRAIN_COLS),
    ),
    (
        "train_throughput_xla.jsonl",
        "Training throughput under XLA flags",
        "`gpu_call.sh TT_XLA=...`: the raw env and the configs of `train_throughput.py` without "
        "XLA flags, then again under each `XLA_FLAGS` value, in one device call.",
        _xla_train_section,
    ),
    (
        "update_profile.jsonl",
        "PPO update profile",
        "`benchmarks/update_profile.py`: `ppo.update` on a synthetic batch of a config's shape, "
        "no simulator. Labels with `+` are variants of agents/ timed in a copy of the tree.",
        _update_section,
    ),
    (
        "update_trace.jsonl",
        "Where the update's GPU time goes",
        "`benchmarks/trace_summary.py` on a Perfetto trace of `update_profile.py --trace`.",
        _trace_section,
    ),
    (
        "env_trace.jsonl",
        "Where the env's GPU time goes",
        "`benchmarks/trace_summary.py` on a Perfetto trace of `env_throughput.py --trace` (the "
        "default env's rollout).",
        _trace_section,
    ),
    (
        "contact_profile.jsonl",
        "Contacts",
        "`benchmarks/contact_profile.py`: how many of the 4 contact slots of each sphere-terrain "
        "pair are active, per control step. Physics, not speed: the device does not matter.",
        _simple(_CONTACT_COLS),
    ),
    (
        "solver_check.jsonl",
        "Solver budget",
        "`benchmarks/solver_check.py`: the base's drift under a fixed command sequence against "
        "an 8-iteration Newton solve, and policies evaluated under another budget.",
        _solver_section,
    ),
    (
        "rocky_field.jsonl",
        "Rocky field",
        "`python -m mjx_parkour.evaluate`: the unseen rocky field. `report`: 10 robots on one "
        "field; `statistical`: robots over 32 field seeds. Rows with rock heights ran a harder "
        "field than the benchmark's (`rock_height_scale`).",
        _eval_section,
    ),
    (
        "training_terrains.jsonl",
        "Training terrains",
        "`python -m mjx_parkour.evaluate benchmark=training_terrains`: robots from the tile "
        "origins of the training grid; success is reaching the last waypoint in time.",
        _eval_section,
    ),
    (
        "resume_check.jsonl",
        "Resume equality",
        "`benchmarks/resume_check.py`: the iteration after a resume (a new process restoring the "
        "checkpoint) against the same iteration of the run that went on; 0 is bitwise equal.",
        _simple(_RESUME_COLS),
    ),
    (
        "depth_throughput.jsonl",
        "Depth frames and distillation",
        "`benchmarks/depth_throughput.py`: depth frames per second ray-marched through the "
        "height grid, and one distillation iteration's env steps per second beside phase 1's "
        "training chunk in the same call.",
        _simple(_DEPTH_COLS),
    ),
    (
        "seeds_throughput.jsonl",
        "Seeds as a batch axis",
        "`benchmarks/seeds_throughput.py`: env steps per second over all seeds of a "
        "`num_seeds` x `env.num_envs` layout, each layout in a process of its own, with its "
        "peak and compiled memory.",
        _simple(_SEEDS_COLS),
    ),
    (
        "warp_peer.jsonl",
        "Playground's default engine: MuJoCo Warp",
        "`gpu_call.sh PHASES=warp`: Playground's Go1 rough under `impl=warp` (as Playground ships "
        "it, and with MuJoCo Warp's overflow warnings off: `warn_overflow=0`) and `impl=jax` "
        "beside our default env, Brax PPO's wall-clock rate on each engine, and our default "
        "model's physics (PD and substeps alone) under MuJoCo Warp's own colliders "
        "(`physics_warp`) and under ours (`physics`).",
        _warp_peer_section,
    ),
    (
        "warp_check.jsonl",
        "Our robot under MuJoCo Warp",
        "`benchmarks/warp_check.py`: our default model under MuJoCo Warp's own box and sphere "
        "against heightfield colliders (MuJoCo's convex prisms) beside our env's MJX physics.",
        _warp_check_section,
    ),
    (
        "collider_check.jsonl",
        "Collider and contact cap",
        "One CPU-trained policy on its training grid under each sphere collider and contact cap "
        "(`robot.sphere_collider`, now `robot.terrain_collider`, and `robot.max_contacts`).",
        _eval_section,
    ),
]


def render_docs(data: Data) -> str:
    """The whole of docs/benchmarks.md."""
    out = [
        "# Benchmarks",
        "",
        "Written by `python3 -m benchmarks.make_docs` from the rows in `benchmarks/results/`; do "
        "not edit by hand. Each row carries its device, commit, date, command and note; compare "
        "speeds only between rows of one device call (same device, commit and date), since one "
        "machine's speed varies from call to call. How to run them: [gpu.md](gpu.md).",
        "",
        "## Headline",
        "",
        *headlines.tables(data),
    ]
    done = set()
    for name, title, intro, section in _SECTIONS:
        if name in data:
            out += ["", f"## {title}", "", f"[`{name}`](../benchmarks/results/{name}). {intro}", ""]
            out += section(data[name])
            done.add(name)
    out += [
        "",
        "## Learning checks",
        "",
        "`benchmarks/learning_summary.py` on runs of `python -m mjx_parkour.train` stopped "
        "after a time limit: the mean terrain level's curve and where it got to.",
    ]
    out += _learning_section(data)
    done |= {n for n in data if n.startswith("learning_")}
    for name in sorted(set(data) - done):  # a new results file shows up before it has a section
        out += [
            "",
            f"## {name}",
            "",
            f"[`{name}`](../benchmarks/results/{name}): "
            f"{len(data[name])} rows, no section in benchmarks/make_docs.py yet.",
        ]
    return "\n".join(out) + "\n"


def render_readme(readme: str, data: Data) -> str:
    """``readme`` with the block between BEGIN and END replaced by the headline tables."""
    if readme.count(BEGIN) != 1 or readme.count(END) != 1:
        raise ValueError(f"README.md must hold the lines {BEGIN!r} and {END!r} once each")
    head, rest = readme.split(BEGIN)
    _, tail = rest.split(END)
    return head + BEGIN + "\n" + "\n".join(headlines.tables(data)) + "\n" + END + tail


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a file is stale")
    args = parser.parse_args(argv)
    data = result_rows.load()
    wanted = {DOCS: render_docs(data), README: render_readme(README.read_text(), data)}
    stale = [p for p, text in wanted.items() if not p.exists() or p.read_text() != text]
    if args.check:
        for p in stale:
            print(f"{p.relative_to(ROOT)} is stale: run python3 -m benchmarks.make_docs")
        return 1 if stale else 0
    for p in stale:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(wanted[p])
        print(f"wrote {p.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
