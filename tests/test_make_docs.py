"""docs/benchmarks.md and the README's results tables are what benchmarks/make_docs.py writes."""

import json
from pathlib import Path

import pytest

from benchmarks import headlines, make_docs, result_rows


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


def test_every_results_file_gets_a_section(tmp_path: Path):
    _write(tmp_path / "new_benchmark.jsonl", [dict(name="x", device="cpu", commit="c", date="d")])
    data = {**result_rows.load(), **result_rows.load(tmp_path)}
    assert "## new_benchmark.jsonl" in make_docs.render_docs(data)


def test_readme_needs_its_markers():
    with pytest.raises(ValueError, match="must hold the lines"):
        make_docs.render_readme("# no markers\n", result_rows.load())


def test_resume_depth_and_seeds_rows_get_their_tables():
    call = dict(device="gpu:NVIDIA H100 80GB HBM3 x1", commit="c", date="d", command="x")
    data = {
        "resume_check.jsonl": [
            dict(
                call,
                name="resume_check",
                config="smoke",
                resumed_at=4,
                compared_iteration=5,
                bitwise_equal=False,
                max_abs_param_diff=3e-7,
                max_abs_metric_diff=1e-5,
                worst_metric="loss/value",
            ),
            dict(
                call,
                name="resume_check",
                config="smoke",
                resumed_at=4,
                compared_iteration=5,
                bitwise_equal=True,
                max_abs_param_diff=0.0,
                max_abs_metric_diff=0.0,
                worst_metric=None,
                xla_flags="--xla_gpu_deterministic_ops=true",
            ),
        ],
        "depth_throughput.jsonl": [
            dict(call, name="depth_frames", num_envs=8192, unroll=4, frames_per_s=123_456),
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
    assert "| moe_dense | 4x2048 | 654,321 | 0.93 | 12.3 |" in text
    assert "| moe_dense | 16x2048 | out of memory |" in text
