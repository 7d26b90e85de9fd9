"""mjx_parkour.render without MJX: the PNG, the missing-GL error, and (where GL works) frames."""

import json
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from PIL import Image

from configs import smoke
from envs import terrain
from mjx_parkour import render
from mjx_parkour.config import cli
from mjx_parkour.evaluate import course, evaluate, picture

REPO = Path(__file__).resolve().parents[1]


def _course(num_robots: int):
    tiles = terrain.rocky_field(0, smoke.get_config().env.terrain)
    offsets = np.linspace(-1.0, 1.0, num_robots)
    return tiles, course.lane_grid(tiles, np.zeros((num_robots, 2), int), offsets)


def test_course_png_and_paths_break_at_resets(tmp_path):
    tiles, grid = _course(2)
    starts, goals = grid.origins[0, :, :2], grid.final_goals[0]
    t = np.linspace(0.0, 1.0, 40)[:, None]
    xy = starts[None] + t[..., None] * (goals - starts)[None]  # [40, 2, 2] straight walks
    xy[20:, 1] = xy[:20, 1]  # robot 1 falls at step 20 and restarts from its start
    paths = picture.broken_paths(xy)
    assert np.isnan(paths[:, 1, 0]).nonzero()[0].tolist() == [20]
    assert not np.isnan(paths[:, 0]).any()
    out = tmp_path / "course.png"
    picture.course_png(
        tiles,
        starts,
        goals,
        out,
        trajectories_xy=xy,
        time_to_goal_s=np.array([0.8, np.inf]),
        goal_radius_m=0.3,
        dpi=60,
    )
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape[0] > 100 and image.shape[1] > 300 and image.std() > 10


def test_missing_gl_is_a_clear_error(monkeypatch, capsys):
    def no_gl(*args, **kwargs):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    with pytest.raises(render.RenderError, match="MUJOCO_GL=egl .*libegl1.*libosmesa6"):
        render.check_gl()
    # The GL check comes before loading anything; out=none (PNG only) skips it.
    assert render.main(["checkpoint=/nonexistent/run"]) == 2
    assert "apt-get install libosmesa6" in capsys.readouterr().err
    assert render.main(["checkpoint=/nonexistent/run", "out=none"]) == 2
    assert "'/nonexistent/run' does not exist" in capsys.readouterr().err


_FRAMES_SCRIPT = """
import json, sys
import numpy as np
from configs import smoke
from envs import a1, terrain
from mjx_parkour import render
from mjx_parkour.evaluate import course

tiles = terrain.rocky_field(0, smoke.get_config().env.terrain)
grid = course.lane_grid(tiles, np.zeros((2, 2), int), np.array([-1.0, 1.0]))
model = render.mj_model(grid, a1.RobotConfig())
qpos = np.zeros((6, 2, model.nq))
qpos[..., :2] = grid.origins[0, :, :2]
qpos[..., 2], qpos[..., 3], qpos[..., 7:] = 0.3, 1.0, a1.DEFAULT_POSE
qpos[..., 0] += np.linspace(0.0, 0.5, 6)[:, None]
try:
    frames = np.stack(list(render.render_frames(model, qpos, every=2, width=96, height=64)))
except render.RenderError as e:
    print(json.dumps({"error": str(e)}))
    sys.exit(0)
out = sys.argv[1]
count = render.write_video(iter(frames), 25, mp4_path=out + "/v.mp4", gif_path=out + "/v.gif")
assert count == len(frames)
print(json.dumps({"shape": frames.shape, "std": float(frames.std())}))
"""


def test_render_frames_and_videos(tmp_path):
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL") or "egl")
    proc = subprocess.run(
        [sys.executable, "-c", _FRAMES_SCRIPT, str(tmp_path)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if "error" in result:
        pytest.skip(f"no OpenGL backend here: {result['error']}")
    assert result["shape"] == [3, 64, 96, 3] and result["std"] > 5
    assert (tmp_path / "v.mp4").read_bytes()[4:8] == b"ftyp"
    assert Image.open(tmp_path / "v.gif").n_frames == 2


def test_cli_takes_the_harder_field_and_names_bad_values():
    args = cli.parse(render.RenderArgs, ["checkpoint=run", "rock_height_scale=1.5", "out=none"])
    assert args.rock_height_scale == 1.5 and args.out is None
    assert args.png_path == Path("course.png") and args.frame_size == (640, 480)
    with pytest.raises(ValueError, match="rock_height_scale expects float, got 'tall'"):
        cli.parse(render.RenderArgs, ["checkpoint=run", "rock_height_scale=tall"])
    with pytest.raises(ValueError, match="valid keys at the top level: .*rock_height_scale"):
        cli.parse(render.RenderArgs, ["checkpoint=run", "rock_scale=2"])


def test_bad_seconds_are_reported_as_seconds(capsys):
    """seconds=-1 was reported as time_limit_s, the evaluator's name for it."""
    for value, message in [
        ("-1", "seconds must be > 0, got -1.0"),
        ("inf", "seconds must be a finite number, got inf"),
    ]:
        assert render.main(["checkpoint=run", f"seconds={value}", "out=none"]) == 2
        err = capsys.readouterr().err
        assert f"error: {message}" in err and "time_limit_s" not in err
    cfg = smoke.get_config()  # shorter than a control step: caught once the config is known
    with pytest.raises(ValueError, match="seconds must be a finite number of seconds, at least"):
        evaluate.benchmark_setup(cfg, "rocky_field", "report", 3, 0.01, limit_key="seconds")
