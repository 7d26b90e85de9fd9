"""docs/benchmarks.md and the README's results tables are what benchmarks/make_docs.py writes."""

import json
from pathlib import Path

import pytest

from benchmarks import headlines, learning_summary, make_docs, result_rows


def test_committed_docs_are_generated_from_the_committed_rows():
    data = result_rows.load()
    assert make_docs.DOCS.read_text() == make_docs.render_docs(data), (
        "docs/benchmarks.md is stale: run python3 -m benchmarks.make_docs"
    )
    readme = make_docs.README.read_text()
    assert readme == make_docs.render_readme(readme, data), (
        "README.md's results tables are stale: run python3 -m benchmarks.make_docs"
    )


def _write(path: Path, rows: list[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _env_row(commit: str, name: str, variant: str, env_steps_per_s: int) -> dict:
    row = dict(
        device="gpu:NVIDIA H100 80GB HBM3 x1",
        date="d",
        command="c",
        commit=commit,
        name=name,
        variant=variant,
        num_envs=8192,
        env_steps_per_s=env_steps_per_s,
        physics_steps_per_s=4,
        compile_s=1.0,
    )
    if name == "a1_parkour":
        row.update(num_contacts=32 if variant == "all_slots" else 16, obs_size=753, hfield=[38, 34])
    return row


def test_headlines_take_the_last_matching_row_and_its_call():
    env = [
        _env_row("a", "a1_parkour", "default", 1),
        _env_row("a", "playground_go1_rough", "impl=jax", 2),
        _env_row("b", "a1_parkour", "default", 123_456),
        _env_row("b", "playground_go1_rough", "impl=jax", 654_321),
        _env_row("c", "a1_parkour", "all_slots", 999),
    ]
    lines = headlines._env_headline(env)
    text = "\n".join(lines)
    assert "123,456" in text and "654,321" in text  # the last default row and its call's peer
    assert "999" not in text and "| 1 |" not in text
    with pytest.raises(LookupError, match="the A1 env on a GPU"):
        headlines._env_headline([dict(r, device="cpu:cpu x1") for r in env])


def test_training_headline_keeps_to_the_original_robot_with_brax_of_its_call():
    call = dict(device="gpu:NVIDIA H100 80GB HBM3 x1", date="2026-12-22", command="c", unroll=24)
    old = dict(call, commit="a", robot=dict(result_rows.FEET_AND_TRUNK))
    new = dict(call, commit="b", robot=dict(result_rows.ORIGINAL_ROBOT))

    def train(base, config, envs, sps):
        return dict(
            base,
            name="a1_parkour_train",
            config=config,
            num_envs=envs,
            env_steps_per_s=sps,
            iteration_s=0.5,
        )

    rows = [
        dict(old, name="a1_parkour", num_envs=2048, env_steps_per_s=1000),
        train(old, "baseline_modified", 2048, 111_111),
        dict(new, name="a1_parkour", num_envs=8192, env_steps_per_s=4000),
        train(new, "baseline_modified", 8192, 3000),
        train(new, "moe_dense", 8192, 2000),
        dict(new, name="brax_ppo_go1_rough", num_envs=8192, env_steps_per_s=345_678),
    ]
    text = "\n".join(headlines._train_headline(rows))
    assert "| baseline_modified | original's collision set |" in text and "| 0.75x |" in text
    assert "| 0.50x |" in text and "345,678" in text
    assert "111,111" not in text  # the other robot's 2048-env row stays in docs/benchmarks.md
    # a later call without Brax PPO leaves the headline to the call that has it
    later = dict(new, commit="c")
    rows += [
        dict(later, name="a1_parkour", num_envs=8192, env_steps_per_s=9000),
        train(later, "baseline_modified", 8192, 7777),
    ]
    text = "\n".join(headlines._train_headline(rows))
    assert "345,678" in text and "| 0.75x |" in text and "7,777" not in text
    # with no Brax PPO row at all, the last call's rows
    text = "\n".join(headlines._train_headline([r for r in rows if "brax" not in r["name"]]))
    assert "7,777" in text and "3,000" not in text


def test_gpu_lines_read_seeds_phase2_and_resume_of_one_call():
    call = dict(device="gpu:NVIDIA H100 80GB HBM3 x1", commit="c", date="d")
    seeds = [
        dict(call, layout="4x2048", config="baseline_modified", vs_1x8192=1.016),
        dict(call, layout="4x2048", config="moe_dense", vs_1x8192=0.93),
        dict(call, layout="16x2048", config="moe_dense", peak_mem_gb=31.48),
    ]
    depth = [
        dict(call, name="depth_frames", num_envs=8192, frames_per_s=29_785),
        dict(
            call,
            name="a1_parkour_distill",
            config="baseline_modified",
            num_envs=1024,
            env_steps_per_s=44_141,
        ),
        dict(
            call,
            name="a1_parkour_train",
            config="baseline_modified",
            num_envs=1024,
            env_steps_per_s=158_709,
        ),
    ]
    resume = [
        dict(call, commit="old", xla_flags="--f", bitwise_equal=False),
        dict(call, bitwise_equal=False, max_abs_param_diff=0.000623),
        dict(call, xla_flags="--xla_gpu_deterministic_ops=true", bitwise_equal=True),
    ]

    def rocky(policy, config, step, rate, **extra):
        return dict(
            call,
            policy=policy,
            checkpoint=f"/tmp/distill/{config}",
            teacher_config=config,
            step=20,
            teacher_step=step,
            num_robots=1024,
            success_rate=rate,
            **extra,
        )

    students = [
        rocky("student", "baseline_modified", 1040, 0.5957),
        rocky("teacher", "baseline_modified", 1040, 0.9492),
        rocky("student", "moe_dense", 870, 0.002),
        rocky("teacher", "moe_dense", 870, 0.6865),
        dict(call, config="baseline_modified", success_rate=0.11),  # a phase-1 row
    ]
    data = {
        "seeds_throughput.jsonl": seeds,
        "depth_throughput.jsonl": depth,
        "rocky_field.jsonl": students,
    }
    text = "\n".join(headlines._gpu_lines({**data, "resume_check.jsonl": resume}))
    assert (
        "depth students after 20 distillation iterations, rocky-field success of 1,024 robots: "
        "baseline_modified 59.6% (its teacher, iteration 1,040: 94.9%), "
        "moe_dense 0.2% (its teacher, iteration 870: 68.7%)"
    ) in text
    assert "1.02x (baseline_modified) and 0.93x (moe_dense)" in text and "31.5 GB" in text
    assert "29,785 depth frames/s" in text and "44,141" in text and "158,709" in text
    assert "is bitwise equal under `--xla_gpu_deterministic_ops=true`" in text
    assert "up to 0.00062" in text
    cpu = [dict(r, device="cpu:cpu x1") for r in resume]
    assert "- resume:" not in "\n".join(headlines._gpu_lines({**data, "resume_check.jsonl": cpu}))
    assert headlines._gpu_lines({}) == []


def test_the_seeds_learning_line_compares_the_configs_at_an_iteration_both_logged():
    call = dict(name="learning_check_seeds", device="gpu:NVIDIA H200 x1", commit="c", date="e")

    def run(config, logged, means, **at):
        band = dict(mean=means, low=[m - 0.1 for m in means], high=[m + 0.1 for m in means])
        curve = dict(iteration=logged, terrain_level=band)
        return dict(call, config=config, num_seeds=4, num_envs=2048, curve=curve, **at)

    rows = [
        dict(run("moe_dense", [10], [9.0]), date="d"),  # an older call
        run("baseline_modified", [10, 20, 30], [1.0, 2.0, 3.0], iterations=30, train_wall_s=9),
        run("moe_dense", [10, 20], [0.5, 1.5], iterations=20, train_wall_s=9),
    ]
    text = "\n".join(headlines._gpu_lines({"learning_h200_seeds.jsonl": rows}))
    assert "at iteration 20, baseline_modified 2.00 (1.90–2.10), moe_dense 1.50 (1.40–1.60)" in text
    assert "baseline_modified 30 in 9 s, moe_dense 20 in 9 s (NVIDIA H200)" in text


def test_the_learning_headline_takes_both_configs_of_the_moes_call():
    def run(config, commit, last, wall_s=1):
        curve = dict(iteration=[10, 20], terrain_level=[0.1, last])
        return dict(
            name="learning_check",
            device="gpu:NVIDIA H100 80GB HBM3 x1",
            date="d",
            commit=commit,
            config=config,
            robot=dict(result_rows.ORIGINAL_ROBOT),
            num_envs=2048,
            train_wall_s=wall_s,
            iterations=20,
            terrain_level_first=1.0,
            terrain_level_min=0.1,
            terrain_level_last=last,
            curve=curve,
        )

    rows = [run("baseline_modified", "a", 3.25), run("moe_dense", "a", 3.5)]
    text = "\n".join(headlines._learning_headline([*rows, run("baseline_modified", "b", 4.75)]))
    assert "→ 3.25 |" in text and "→ 3.5 |" in text and "4.75" not in text
    assert "side by side in one device call" in text
    text = "\n".join(headlines._learning_headline([rows[1], run("baseline_modified", "b", 4.75)]))
    assert "→ 4.75 |" in text and "side by side" not in text  # no MLP in the MoE's call
    # a later, shorter call (a distillation's teachers) leaves the longer one in the headline
    short = [run("baseline_modified", "c", 1.5, wall_s=0.5), run("moe_dense", "c", 0.5, wall_s=0.5)]
    text = "\n".join(headlines._learning_headline([*rows, *short]))
    assert "→ 3.25 |" in text and "→ 3.5 |" in text and "→ 0.5 |" not in text


def test_warp_rows_get_their_tables():
    call = dict(device="gpu:NVIDIA H100 80GB HBM3 x1", commit="c", date="d", command="x")
    peer = [
        dict(_env_row("c", "playground_go1_rough", "impl=warp", 812_345), **call),
        dict(call, name="brax_ppo_go1_rough", impl="warp", num_envs=8192, env_steps_per_s=4321),
    ]
    probe = {
        f"{g}_depth_{e}_m": dict(knees=0.053, belly=0.004)
        for g in ("legs", "trunk")
        for e in ("mjx", "warp", "mjx_no_legs")
    }
    check = [
        dict(
            call,
            name="warp_check",
            num_envs=16,
            seconds=3.0,
            base_height_mjx_m=0.27,
            base_height_warp_m=0.26,
            max_abs_qpos_diff=0.04,
            within_1cm=1.0,
        ),
        dict(call, name="warp_probe", legs_normal_y_mjx=0.0, legs_normal_y_warp=0.98, **probe),
    ]
    text = make_docs.render_docs(
        {**result_rows.load(), "warp_peer.jsonl": peer, "warp_check.jsonl": check}
    )
    assert "| playground_go1_rough | impl=warp |" in text and "| 812,345 |" in text
    assert "| brax_ppo_go1_rough | warp | 8,192 | 4,321 |" in text
    assert "| 16 | 3.0 | 0.2700 | 0.2600 | 0.0400 | 100.0% |" in text
    assert "| 5.3 | 5.3 | 5.3 | 0.4 | 0.4 | 0.00 | 0.98 |" in text


def test_an_xla_flags_row_is_read_against_the_env_and_itself_without_flags_of_its_call():
    call = dict(device="gpu:NVIDIA H200 x1", commit="c", date="d", command="x", num_envs=8192)
    flags = dict(xla_flags="--xla_gpu_triton_gemm_any=true")
    rows = [
        dict(call, name="a1_parkour", env_steps_per_s=800_000),
        dict(call, name="a1_parkour_train", config="moe_dense", env_steps_per_s=400_000),
        dict(call, name="a1_parkour", env_steps_per_s=1_000_000, **flags),
        dict(call, name="a1_parkour_train", config="moe_dense", env_steps_per_s=600_000, **flags),
        # another call's row without flags is no baseline of this call's
        dict(call, commit="e", name="a1_parkour_train", config="moe_dense", env_steps_per_s=1),
    ]
    text = make_docs.render_docs({**result_rows.load(), "train_throughput_xla.jsonl": rows})
    section = text.split("## Training throughput under XLA flags")[1].split("\n## ")[0]
    assert "| none | a1_parkour_train | moe_dense |  | 8,192 | 400,000 |" in section
    assert "| 0.50x | 1.00x |" in section  # 400k of the raw env's 800k, against itself
    assert "`--xla_gpu_triton_gemm_any=true` | a1_parkour_train |" in section
    assert "| 0.60x | 1.50x |" in section  # 600k of 1M under the flag; 1.5x its rate without


def test_every_results_file_gets_a_section(tmp_path: Path):
    _write(tmp_path / "new_benchmark.jsonl", [dict(name="x", device="cpu", commit="c", date="d")])
    data = {**result_rows.load(), **result_rows.load(tmp_path)}
    assert "## new_benchmark.jsonl" in make_docs.render_docs(data)


def test_readme_needs_its_markers():
    with pytest.raises(ValueError, match="must hold the lines"):
        make_docs.render_readme("# no markers\n", result_rows.load())


def test_resume_depth_and_seeds_rows_get_their_tables():
    call = dict(device="gpu:NVIDIA H100 80GB HBM3 x1", commit="c", date="d", command="x")
    resume = dict(call, name="resume_check", config="smoke", resumed_at=4, compared_iteration=5)
    data = {
        "resume_check.jsonl": [
            dict(
                resume,
                bitwise_equal=False,
                max_abs_param_diff=3e-7,
                max_abs_metric_diff=1e-5,
                worst_metric="loss/value",
            ),
            dict(
                resume,
                bitwise_equal=True,
                max_abs_param_diff=0.0,
                max_abs_metric_diff=0.0,
                worst_metric=None,
                xla_flags="--xla_gpu_deterministic_ops=true",
            ),
        ],
        "depth_throughput.jsonl": [
            dict(call, name="depth_frames", num_envs=8192, unroll=4, frames_per_s=123_456),
            dict(
                call,
                name="a1_parkour_train",
                config="moe_dense",
                num_envs=1024,
                unroll=24,
                env_steps_per_s=98_765,
            ),
        ],
        "seeds_throughput.jsonl": [
            dict(
                call,
                name="a1_parkour_train_seeds",
                config="moe_dense",
                layout="4x2048",
                env_steps_per_s=654_321,
                vs_1x8192=0.93,
                peak_mem_gb=12.3,
            ),
            dict(
                call,
                name="a1_parkour_train_seeds",
                config="moe_dense",
                layout="16x2048",
                error="RESOURCE_EXHAUSTED",
                oom=True,
            ),
        ],
    }
    text = make_docs.render_docs({**result_rows.load(), **data})
    assert "no section in benchmarks/make_docs.py" not in text
    assert "| smoke | none | 5 after resume at 4 | False | 3e-07 | 1e-05 | loss/value |" in text
    assert "| --xla_gpu_deterministic_ops=true | 5 after resume at 4 | True | 0 | 0 |" in text
    assert "| depth_frames |  | 8,192 | 4 | 123,456 |" in text
    assert "| a1_parkour_train | moe_dense | 1,024 |  | – | 98,765 |" in text
    assert "| moe_dense | 4x2048 | 654,321 | 0.93 | 12.3 |" in text
    assert "| moe_dense | 16x2048 | out of memory |" in text


def _run_dir(tmp_path: Path, levels_by_seed: dict[int | None, list[float]]) -> Path:
    """A run directory with the config and metrics fields that learning_summary reads."""
    run = tmp_path / "run"
    run.mkdir()
    cfg = dict(
        name="moe_dense",
        network=dict(actor="moe"),
        env=dict(
            num_envs=2048,
            terrain=dict(num_rows=10, num_cols=40),
            robot=dict(trunk_shape="box", leg_collisions=True),
        ),
    )
    (run / "config.json").write_text(json.dumps(cfg))
    rows = []
    for i in range(len(next(iter(levels_by_seed.values())))):
        for seed, levels in levels_by_seed.items():
            row = {
                "iteration": 10 * (i + 1),
                "step": 491_520 * (i + 1),
                "wall_time": 5.0 * i,
                "perf/chunk_s": 5.0,
                "env/terrain_level": levels[i],
                "episode/reward": 0.1 * i,
                "episode/length": 100.0,
            }
            rows.append(row if seed is None else {**row, "seed": seed})
    _write(run / "metrics.jsonl", rows)
    return run


def test_a_learning_check_of_seeds_gets_its_band_and_each_seed(tmp_path: Path):
    run = _run_dir(tmp_path, {0: [1.0, 0.5, 2.0, 3.5], 1: [1.0, 0.2, 1.5, 2.5]})
    row = learning_summary.summarize(run, note="two seeds")
    assert row["name"] == "learning_check_seeds" and row["seeds"] == [0, 1]
    assert row["per_seed"]["0"]["first_iteration_at_level"]["3"] == 40
    assert row["per_seed"]["1"]["first_iteration_at_level"]["3"] is None
    last = row["terrain_level_last_matched"]
    assert last["iteration"] == 40 and last["mean"] == 3.0 and last["by_seed"] == [3.5, 2.5]
    assert last["ci95"][0] < 2.5 and last["ci95"][1] > 3.5  # t(1) interval of two seeds is wide
    text = make_docs.render_docs({**result_rows.load(), "learning_h100_seeds.jsonl": [row]})
    assert "| moe_dense | 2,048 | 2 | 40 | 20 | 3.00 (" in text
    assert ") at 40 | 3.50, 2.50 | 40, – |" in text


def test_a_one_seed_learning_check_counts_levels_after_the_curriculums_fall(tmp_path: Path):
    run = _run_dir(tmp_path, {None: [1.2, 0.1, 1.0, 2.0]})
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    for r in rows[2:]:  # resumed in a later process: 1000 s between the chunks
        r["wall_time"] += 1000.0
    _write(run / "metrics.jsonl", rows)
    row = learning_summary.summarize(run)
    assert row["name"] == "learning_check" and row["terrain_level_min"] == 0.1
    assert row["first_iteration_at_level"] == {"1": 30, "2": 40, "3": None, "4": None, "5": None}
    # training time is the chunks' 5 s each, not the wall clock with the pause
    assert row["train_wall_s"] == 20
    assert row["seconds_at_level"] == {"1": 15, "2": 20, "3": None, "4": None, "5": None}


def test_a_learning_check_reports_the_diagnostics_near_the_matched_iteration(tmp_path: Path):
    run = _run_dir(tmp_path, {None: [1.2, 0.1, 1.0, 2.0]})
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    for r, crawl in zip(rows, [0.5, 0.4, 0.2, 0.1], strict=True):
        r.update({"contact/crawl": crawl, "episode/end_roll": 2 * crawl})
    _write(run / "metrics.jsonl", rows)
    row = learning_summary.summarize(run, at_iteration=30)
    assert row["curve"]["crawl"] == [0.5, 0.4, 0.2, 0.1]
    assert "trunk_contact" not in row["curve"]  # not logged: no curve of Nones
    at = row["diagnostics_at"]  # the chunks of iterations 27-30: iteration 30's alone
    assert at == {"iteration": 30, "chunks": 1, "terrain_level": 1.0, "crawl": 0.2, "end_roll": 0.4}
    assert learning_summary.summarize(run)["diagnostics_at"]["iteration"] == 40
    assert learning_summary.matched_iteration([run, run]) == 40


def test_a_bfloat16_learning_check_is_labelled_and_kept_out_of_the_headline(tmp_path: Path):
    run = _run_dir(tmp_path, {None: [1.2, 0.1, 1.0, 2.0]})
    cfg = json.loads((run / "config.json").read_text())
    cfg["network"]["activation_dtype"] = "bfloat16"
    (run / "config.json").write_text(json.dumps(cfg))
    row = dict(learning_summary.summarize(run), device="gpu:NVIDIA H100 80GB HBM3 x1")
    assert row["activation_dtype"] == "bfloat16"
    data = result_rows.load()
    data["learning_h100.jsonl"] = data["learning_h100.jsonl"] + [row]
    assert "| moe_dense (bfloat16) | original's collision set |" in make_docs.render_docs(data)
    assert "(bfloat16)" not in "\n".join(headlines.tables(data))


def test_a_students_rocky_rows_name_the_student_and_its_teacher():
    row = dict(
        device="gpu:NVIDIA H200 x1",
        commit="c",
        date="d",
        benchmark="rocky_field",
        protocol="statistical",
        config="distill_moe_dense",
        teacher_config="moe_dense",
        step=20,
        teacher_step=870,
        num_robots=1024,
        time_limit_s=75.0,
        success_rate=0.5,
        falls_per_robot=0.1,
        mean_progress_m=6.0,
        course_length_m=12.0,
    )
    text = "\n".join(
        make_docs._eval_section([dict(row, policy="student"), dict(row, policy="teacher")])
    )
    assert "| distill_moe_dense: the student |  | 20 |" in text
    assert "| distill_moe_dense: its teacher (moe_dense) |  | 870 |" in text
