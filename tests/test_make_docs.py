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


def test_headlines_take_the_last_matching_row_and_its_call():
    call = dict(device="gpu:NVIDIA H100 80GB HBM3 x1", date="d", command="c")
    env = [
        dict(
            call,
            commit="a",
            name="a1_parkour",
            variant="default",
            num_contacts=16,
            num_envs=8192,
            env_steps_per_s=1,
            physics_steps_per_s=4,
            compile_s=1.0,
            obs_size=753,
            hfield=[38, 34],
        ),
        dict(
            call,
            commit="a",
            name="playground_go1_rough",
            variant="impl=jax",
            num_envs=8192,
            env_steps_per_s=2,
            physics_steps_per_s=10,
            compile_s=1.0,
        ),
        dict(
            call,
            commit="b",
            name="a1_parkour",
            variant="default",
            num_contacts=16,
            num_envs=8192,
            env_steps_per_s=123_456,
            physics_steps_per_s=4,
            compile_s=1.0,
            obs_size=753,
            hfield=[38, 34],
        ),
        dict(
            call,
            commit="b",
            name="playground_go1_rough",
            variant="impl=jax",
            num_envs=8192,
            env_steps_per_s=654_321,
            physics_steps_per_s=10,
            compile_s=1.0,
        ),
        dict(
            call,
            commit="c",
            name="a1_parkour",
            variant="all_slots",
            num_contacts=32,
            num_envs=8192,
            env_steps_per_s=999,
            physics_steps_per_s=4,
            compile_s=1.0,
        ),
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
