"""A depth student's run through evaluate and render: student and teacher rows on one course,
the depth frames beside the video, and the command-line errors.

The run is written here without training (a tiny student on the test env's config, the smoke
config's untrained teacher), so only the slow tests compile the env: the student's and the
teacher's evaluation (in process) and the student's recording (in a render subprocess).
"""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from agents import student as st
from mjx_parkour import checkpoint, config, render
from mjx_parkour.config import cli, configlib
from mjx_parkour.distill import depth_student
from mjx_parkour.evaluate import evaluate, student_eval
from tests.conftest import tiny_env_config

REPO = Path(__file__).resolve().parents[1]
TINY_STUDENT = st.StudentConfig(
    conv_channels=(4, 4), backbone_hidden=8, backbone_out=4, combination_hidden=8, gru_size=6
)
COURSE_ARGS = ["num_robots=2", "time_limit_s=0.2"]  # 10 control steps, frames at steps 1 and 6


@pytest.fixture(scope="module")
def student_run(tmp_path_factory) -> Path:
    """A run directory as mjx_parkour.distill writes it: configs and an iteration-2 checkpoint."""
    teacher_cfg = dataclasses.replace(config.load(["config=smoke"])[0], env=tiny_env_config())
    cfg = depth_student.DistillConfig(
        teacher="runs/teacher", teacher_step=3, env=tiny_env_config(), student=TINY_STUDENT
    )
    student = depth_student.make_student(teacher_cfg, cfg)
    teacher = student.networks.init(jax.random.key(0))
    params = student.init(jax.random.key(1), teacher)
    kept = {k: teacher[k] for k in st.ACTOR_KEYS}
    run_dir = tmp_path_factory.mktemp("student")
    items = {checkpoint.POLICY_ITEM: params, depth_student.TEACHER_ITEM: kept}
    checkpoint.save(run_dir, 2, items, cfg)
    configlib.save_json(teacher_cfg, run_dir / depth_student.TEACHER_CONFIG)
    return run_dir


def test_depth_frames_tile_beside_the_video():
    frame = np.linspace(-0.5, 0.5, 6 * 8).reshape(6, 8).astype(np.float32)
    image = render.depth_image(frame, 15)  # scaled 2x, a black row above and two below
    assert image.shape == (15, 16, 3) and image.dtype == np.uint8
    assert image[1, 0, 0] == 255 and image[-3, -1, 0] == 0  # near bright, far black
    assert (image[0] == 0).all() and (image[-2:] == 0).all() and image[1:-2].std() > 50
    assert render.depth_image(frame[:, :7], 6).shape == (6, 8, 3)  # one black column added
    video = np.full((15, 20, 3), 7, np.uint8)
    tiled = list(render.beside(iter([video, video]), frame[None].repeat(2, 0)))
    assert len(tiled) == 2 and tiled[0].shape == (15, 36, 3)
    np.testing.assert_array_equal(tiled[0][:, :20], video)


def test_a_student_run_saved_before_checkpoints_had_items_reads(student_run, tmp_path):
    """Earlier versions saved the whole distillation carry as one state item: evaluation reads
    its student and teacher as it reads today's items."""
    cfg, _, params, _ = depth_student.load_student(student_run)
    teacher_cfg = configlib.load_json(config.TrainConfig, student_run / "teacher_config.json")
    student = depth_student.make_student(teacher_cfg, cfg)
    kept = depth_student.load_teacher(student_run, student, 2)
    old = depth_student.Carry(
        student=st.StudentState(params=params, opt_state=None),
        teacher=kept,
        env_state=None,
        depth=None,
        key=None,
        iteration=np.int32(2),
    )
    run = tmp_path / "old"
    checkpoint.save(run, 2, {checkpoint.LEGACY_ITEM: old}, cfg)
    configlib.save_json(teacher_cfg, run / depth_student.TEACHER_CONFIG)
    _, _, got, step = depth_student.load_student(run)
    assert step == 2
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(a, b)
    got = depth_student.load_teacher(run, student, 2)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(kept), strict=True):
        np.testing.assert_array_equal(a, b)


def test_command_line_errors_name_the_bad_input(student_run, tmp_path, capsys):
    run = f"checkpoint={student_run}"
    assert evaluate.main([run, "with_teacher=maybe"]) == 2
    assert "with_teacher expects bool, got 'maybe'" in capsys.readouterr().err
    assert evaluate.main([run, "step=7", *COURSE_ARGS]) == 2
    assert "available steps: 2" in capsys.readouterr().err
    assert evaluate.main([run, "protocol=fast"]) == 2
    assert "protocol must be one of ('report', 'statistical')" in capsys.readouterr().err
    # A teacher's run has no with_teacher=; render's depth=true needs a student.
    assert evaluate.main([f"checkpoint={tmp_path}", "with_teacher=true"]) == 2
    assert "with_teacher=true needs a depth student's run" in capsys.readouterr().err
    assert render.main([f"checkpoint={tmp_path}", "depth=true", "out=none"]) == 2
    assert "depth=true needs a depth student's run" in capsys.readouterr().err
    with pytest.raises(ValueError, match="depth expects bool, got 'on'"):
        cli.parse(render.RenderArgs, [run, "depth=on"])


def test_the_students_row_is_written_before_its_teacher_is_evaluated(
    student_run, tmp_path, monkeypatch
):
    """A call cut while the teacher ran (after the student's evaluation) lost both rows."""

    def timed(evaluator, params, seed):
        if evaluator == "teacher":
            assert json.loads(out.read_text())["policy"] == "student"
            raise ValueError("cut while the teacher ran")
        summary = dict(num_robots=2, success_rate=0.5, ci95=[0.1, 0.9], first_try_successes=1)
        summary.update(mean_time_to_goal_s=None, falls_per_robot=0.0, course_length_m=2.0)
        return dict(summary, mean_progress_m=1.0)

    monkeypatch.setattr(student_eval, "make_evaluator", lambda *a, policy, **k: policy)
    monkeypatch.setattr(student_eval, "_timed", timed)
    out = tmp_path / "rows.jsonl"
    argv = [f"checkpoint={student_run}", *COURSE_ARGS, "with_teacher=true", f"out={out}"]
    assert evaluate.main(argv) == 2
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert row["policy"] == "student" and row["command"].endswith(f"out={out}")


@pytest.mark.slow
def test_student_and_teacher_rows_on_the_same_course(student_run, tmp_path, capsys):
    out = tmp_path / "rows.jsonl"
    hits = evaluate.make_evaluator.cache_info()
    argv = [f"checkpoint={student_run}", *COURSE_ARGS, "with_teacher=true", f"out={out}"]
    assert evaluate.main(argv) == 0
    assert evaluate.make_evaluator.cache_info() == hits  # the teacher's evaluator is not used
    printed, progress = capsys.readouterr()
    assert "== student" in printed and "== teacher" in printed
    # a call cut mid-evaluation tells from its log where it was
    assert "student: compiled in" in progress and "teacher: compiled in" in progress
    student, teacher = [json.loads(line) for line in out.read_text().splitlines()]
    assert (student["policy"], teacher["policy"]) == ("student", "teacher")
    assert student["camera_pitch_deg"] == [0.0, 1.0] and teacher["camera_pitch_deg"] is None
    for key in ("field_seeds", "num_robots", "course_length_m", "seed", "time_limit_s", "step"):
        assert student[key] == teacher[key], key
    assert student["num_robots"] == 2 and student["policy_steps"] == 10
    assert student["step"] == 2 and student["teacher_step"] == 3 and student["action_delay"]
    for row in (student, teacher):
        assert 0.0 <= row["success_rate"] <= 1.0 and np.isfinite(row["mean_progress_m"])
        assert row["command"].startswith("python -m mjx_parkour.evaluate checkpoint=")


@pytest.mark.slow
def test_render_with_depth_writes_the_frames_beside_the_video(student_run, tmp_path):
    video = tmp_path / "student.mp4"
    argv = [f"checkpoint={student_run}", f"out={video}", "depth=true", "num_robots=2"]
    argv += ["seconds=0.2", "width=96", "height=64"]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL") or "egl")
    proc = subprocess.run(
        [sys.executable, "-m", "mjx_parkour.render", *argv],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    if proc.returncode == 2 and "could not create an OpenGL context" in proc.stderr:
        pytest.skip(f"no OpenGL backend here: {proc.stderr.strip()[-300:]}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert video.read_bytes()[4:8] == b"ftyp" and video.with_suffix(".png").stat().st_size > 0
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(video))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(64, -1, 3) for f in reader]
    # 96 px of video, then the 58 x 87 depth frame (one pixel per pixel at 64 rows) made even.
    assert tuple(meta["size"]) == (96 + 88, 64) and len(frames) == 5  # 10 steps, every 2nd
    depth_part = frames[0][3:61, 96:183].astype(float)
    assert depth_part.std() > 5  # terrain seen, not a blank tile
