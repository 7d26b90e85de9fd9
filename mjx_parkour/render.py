"""Videos and a top-down picture of a trained policy on an evaluation course.

  MUJOCO_GL=egl python -m mjx_parkour.render checkpoint=RUN_DIR [out=video.mp4] [gif=true]
      [key=value ...]   (--help: every key)

The trajectory is simulated by the jitted MJX rollout of ``mjx_parkour.evaluate`` (same course,
lanes, deterministic policy and scoring, with the joint positions recorded), then replayed into
C MuJoCo ``MjData`` and drawn with ``mujoco.Renderer`` from a camera that follows the robots;
the other robots are added to the first one's scene with ``mjv_addGeoms``, each robot tinted
with its colour in the picture. ``out=none`` skips the video and writes only the picture.

A run of ``mjx_parkour.distill`` (a depth student) is simulated by
``mjx_parkour.evaluate.student_eval``'s rollout (the student's evaluation settings: action delay on,
camera pitch U(0, 1) degrees), and ``depth=true`` tiles, right of each video frame, the depth frame
the first robot's encoder saw at that step (near bright, 2 m and beyond black; a new one every 5
control steps, 100 ms old).

OpenGL: MuJoCo reads ``MUJOCO_GL`` once, when it is first imported, so set it in the shell:

- ``MUJOCO_GL=egl``: the GPU driver's EGL on NVIDIA machines; on CPU-only Debian/Ubuntu, Mesa's
  (``apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri``).
- ``MUJOCO_GL=osmesa``: Mesa software rendering (``apt-get install libosmesa6``).

The MP4 is written with imageio-ffmpeg (``pip install imageio-ffmpeg``, which bundles an ffmpeg
binary), the GIF with Pillow (half size, every other frame) and the PNG with matplotlib.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
import warnings
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import jax
import mujoco
import numpy as np

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from envs import a1, terrain
from mjx_parkour import saved_policy
from mjx_parkour.config import cli, configlib
from mjx_parkour.distill import depth_student
from mjx_parkour.evaluate import evaluate, student_eval
from mjx_parkour.evaluate.course import Course, Outcome
from mjx_parkour.evaluate.picture import course_png, robot_colors

log = logging.getLogger("mjx_parkour.render")

_GL_HELP = (
    "offscreen rendering needs an OpenGL backend chosen with MUJOCO_GL before Python starts: "
    "MUJOCO_GL=egl (NVIDIA driver, or on CPU: apt-get install libegl1 libegl-mesa0 "
    "libgl1-mesa-dri) or MUJOCO_GL=osmesa (apt-get install libosmesa6); "
    "pass out=none to write only the PNG"
)
_FLOOR_RGBA = (0.72, 0.66, 0.56, 1.0)


class RenderError(RuntimeError):
    """Rendering or video writing is not possible here; the message says what to install."""


@dataclasses.dataclass(frozen=True, eq=False)
class Recording:
    """A simulated evaluation: the course, every robot's joint positions and its outcome."""

    course: Course
    qpos: np.ndarray  # [T, R, nq], row t after control step t + 1
    outcome: Outcome  # numpy leaves
    ctrl_dt: float
    goal_radius_m: float
    depth_frames: np.ndarray | None = None  # [T, H, W] the first robot's seen frames (students)


def simulate(
    run_dir: str | Path,
    *,
    benchmark: str = "rocky_field",
    num_robots: int = 3,
    seconds: float = 20.0,
    step: int | None = None,
    seed: int = 0,
    field_seed: int = 0,
    rock_height_scale: float = 1.0,
) -> Recording:
    """Loads a checkpoint and records its robots on the course (report fields, given robots).

    A depth student's run records the frames its first robot saw too (``depth_frames``).
    """
    setup = (benchmark, "report", num_robots, seconds, field_seed, rock_height_scale, "seconds")
    frames = None
    if depth_student.is_student_run(run_dir):
        cfg, teacher_cfg = depth_student.load_configs(run_dir)
        course, num_robots, seconds = evaluate.benchmark_setup(
            student_eval.setup_config(cfg, teacher_cfg), *setup
        )
        evaluator = student_eval.make_evaluator(
            cfg, teacher_cfg, course, num_robots, seconds, record=True
        )
        params = depth_student.load_student(run_dir, step)[2]
        outcome, (qpos, frames) = jax.device_get(evaluator(params, jax.random.key(seed)))
        frames = np.asarray(frames)
    else:
        cfg, step = saved_policy.load_config(run_dir, step)
        course, num_robots, seconds = evaluate.benchmark_setup(cfg, *setup)
        evaluator = evaluate.make_evaluator(cfg, course, num_robots, seconds, record=True)
        params = saved_policy.restore_params(run_dir, cfg, step)
        outcome, qpos = jax.device_get(evaluator(params, jax.random.key(seed)))
    return Recording(
        course=evaluator.course,
        qpos=np.asarray(qpos),
        outcome=jax.tree.map(np.asarray, outcome),
        ctrl_dt=evaluator.scoring.ctrl_dt,
        goal_radius_m=course.goal_radius_m,
        depth_frames=frames,
    )


def mj_model(grid: terrain.TerrainGrid, robot: a1.RobotConfig) -> mujoco.MjModel:
    """The C MuJoCo model of the A1 on a grid, as ``ParkourEnv`` builds it (no MJX compile)."""
    hf = terrain.hfield_params(grid)
    model = mujoco.MjModel.from_xml_string(a1.make_xml(robot, hf))
    model.hfield_data[:] = hf["data"]
    # Brighter than the training scene: a sand-coloured floor and a stronger headlight.
    model.geom_rgba[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, a1.FLOOR_GEOM)] = _FLOOR_RGBA
    model.vis.headlight.ambient[:] = 0.45
    model.vis.headlight.diffuse[:] = 0.55
    return model


def _renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # noqa: BLE001  (GLFW, EGL and OSMesa each raise their own types)
        backend = os.environ.get("MUJOCO_GL", "") or "unset (glfw)"
        raise RenderError(
            f"MuJoCo could not create an OpenGL context (MUJOCO_GL={backend}): "
            f"{type(e).__name__}: {e}; {_GL_HELP}"
        ) from e


def check_gl() -> None:
    """Raises RenderError (naming the packages to install) unless offscreen rendering works."""
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    renderer = _renderer(model, 16, 16)
    try:
        renderer.render()
    finally:
        renderer.close()


def _tint(scene: mujoco.MjvScene, first: int, rgba: np.ndarray) -> None:
    for i in range(first, scene.ngeom):
        if scene.geoms[i].category == mujoco.mjtCatBit.mjCAT_DYNAMIC:
            scene.geoms[i].rgba[:] = rgba


def render_frames(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    *,
    every: int = 2,
    width: int = 640,
    height: int = 480,
) -> Iterator[np.ndarray]:
    """Replays every ``every``-th step of all robots into one view that follows them.

    Args:
        model: C model of one robot on the course (``mj_model``).
        qpos: [T, R, nq] joint positions.
        every: step stride between frames.
        width, height: pixels.
    Yields:
        [height, width, 3] uint8 frames, one per ``every`` steps.
    Raises:
        RenderError: no OpenGL context could be made (on the first frame).
    """
    renderer = _renderer(model, width, height)
    datas = [mujoco.MjData(model) for _ in range(qpos.shape[1])]
    colors = robot_colors(qpos.shape[1])
    option, perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.azimuth, camera.elevation = 45.0, -25.0  # behind the robots' left, looking along +x
    lookat = distance = None
    try:
        for t in range(0, qpos.shape[0], every):
            for data, q in zip(datas, qpos[t], strict=True):
                data.qpos[:] = q
                mujoco.mj_kinematics(model, data)
            base = qpos[t, :, :3]
            spread = float(np.ptp(base[:, :2], axis=0).max())
            # Exponential smoothing keeps the view steady when a fallen robot restarts.
            lookat = base.mean(0) if lookat is None else lookat + 0.1 * (base.mean(0) - lookat)
            want = float(np.clip(2.5 + 1.2 * spread, 3.0, 12.0))
            distance = want if distance is None else distance + 0.1 * (want - distance)
            camera.lookat[:], camera.distance = lookat, distance
            renderer.update_scene(datas[0], camera=camera)
            _tint(renderer.scene, 0, colors[0])
            for r in range(1, len(datas)):
                first = renderer.scene.ngeom
                mujoco.mjv_addGeoms(
                    model, datas[r], option, perturb, mujoco.mjtCatBit.mjCAT_DYNAMIC, renderer.scene
                )
                _tint(renderer.scene, first, colors[r])
            yield renderer.render().copy()
    finally:
        renderer.close()


def depth_image(frame: np.ndarray, height: int) -> np.ndarray:
    """A processed depth frame [h, w] in [-0.5, 0.5] as a grey [height, W, 3] uint8 image.

    Near is bright and ``far_m`` black; pixels are scaled up by the whole factor that fits
    ``height`` and the image padded with black to ``height`` rows and an even width.
    """
    scale = max(1, height // frame.shape[0])
    grey = (255 * np.clip(0.5 - frame, 0.0, 1.0)).astype(np.uint8)
    grey = np.repeat(np.repeat(grey, scale, 0), scale, 1)[:height]
    top = (height - grey.shape[0]) // 2
    pad = ((top, height - grey.shape[0] - top), (0, grey.shape[1] % 2))
    return np.repeat(np.pad(grey, pad)[..., None], 3, -1)


def beside(
    frames: Iterable[np.ndarray], depth_frames: Iterable[np.ndarray]
) -> Iterator[np.ndarray]:
    """Each video frame [H, W, 3] with its depth frame (``depth_image``) tiled on the right."""
    for frame, depth_frame in zip(frames, depth_frames, strict=True):
        yield np.concatenate([frame, depth_image(depth_frame, frame.shape[0])], axis=1)


def _mp4_writer(path: Path, width: int, height: int, fps: float):
    try:
        import imageio_ffmpeg
    except ImportError as e:
        raise RenderError(
            "writing MP4 needs imageio-ffmpeg: pip install imageio-ffmpeg "
            "(or pass gif=true out=none for a GIF only)"
        ) from e
    with warnings.catch_warnings():
        # JAX warns on every fork; the child execs ffmpeg at once and never touches JAX.
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        writer = imageio_ffmpeg.write_frames(
            str(path),
            (width, height),
            fps=fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=2,
            output_params=["-loglevel", "error"],
        )
        writer.send(None)  # starts ffmpeg
    return writer


def write_video(
    frames: Iterable[np.ndarray],
    fps: float,
    *,
    mp4_path: str | Path | None = None,
    gif_path: str | Path | None = None,
) -> int:
    """Streams frames into an H.264 MP4 (imageio-ffmpeg) and/or a GIF (Pillow).

    The GIF has half the size and every other frame, since GIFs of full videos get large.

    Args:
        frames: [H, W, 3] uint8 images (even H and W for the MP4).
        fps: frames per second of the input.
        mp4_path, gif_path: outputs; None skips one.
    Returns:
        The number of frames read.
    """
    from PIL import Image

    writer, gif, count = None, [], 0
    try:
        for count, frame in enumerate(frames, start=1):
            if mp4_path is not None:
                if writer is None:
                    writer = _mp4_writer(Path(mp4_path), frame.shape[1], frame.shape[0], fps)
                writer.send(np.ascontiguousarray(frame))
            if gif_path is not None and count % 2 == 1:
                gif.append(Image.fromarray(frame).reduce(2))
    finally:
        if writer is not None:
            writer.close()
    if gif_path is not None and gif:
        duration_ms = round(2000 / fps)
        gif[0].save(gif_path, save_all=True, append_images=gif[1:], loop=0, duration=duration_ms)
    return count


def active_steps(recording: Recording) -> int:
    """Steps until every robot has reached its goal (plus 1 s), or all steps."""
    t = recording.outcome.time_to_goal_s
    total = recording.qpos.shape[0]
    if not np.isfinite(t).all():
        return total
    return min(total, int(round((float(t.max()) + 1.0) / recording.ctrl_dt)))


@dataclasses.dataclass(frozen=True, kw_only=True)
class RenderArgs:
    """The command line of ``python -m mjx_parkour.render``.

    Attributes:
        checkpoint: a run directory of mjx_parkour.train, distill or export.
        benchmark: rocky_field or training_terrains (as mjx_parkour.evaluate's).
        out: the MP4 video; none writes no video (and needs no OpenGL).
        gif: also a GIF (half size, every other frame) beside the video or picture.
        png: the top-down picture; none takes the video's path with .png (course.png).
        num_robots: robots, one lane each.
        seconds: simulated time (the video stops a second after the last robot's goal).
        step: the checkpoint step; none takes the newest complete one.
        seed: PRNG seed of the robots' joint noise and velocity commands.
        field_seed: the rocky field's seed.
        rock_height_scale: multiplies every rock's peak height.
        width: video width in pixels (rounded down to even).
        height: video height in pixels (rounded down to even).
        fps: video frames per second (of simulated time).
        depth: a depth student's run only: its first robot's depth frames beside the video.
    """

    checkpoint: str
    benchmark: str = "rocky_field"
    out: Path | None = Path("video.mp4")
    gif: bool = False
    png: Path | None = None
    num_robots: int = 3
    seconds: float = 20.0
    step: int | None = None
    seed: int = 0
    field_seed: int = 0
    rock_height_scale: float = 1.0
    width: int = 640
    height: int = 480
    fps: float = 25.0
    depth: bool = False

    def validate(self) -> None:
        # ConfigError, not ValueError: the message is the whole error, with no "invalid config".
        if not self.seconds > 0:
            raise configlib.ConfigError(f"seconds must be > 0, got {self.seconds}")
        for key in ("width", "height"):
            if getattr(self, key) < 16:
                raise configlib.ConfigError(f"{key} must be >= 16, got {getattr(self, key)}")
        if not self.fps > 0:
            raise configlib.ConfigError(f"fps must be > 0, got {self.fps}")

    @property
    def png_path(self) -> Path:
        return self.png or (self.out or Path("course.mp4")).with_suffix(".png")

    @property
    def frame_size(self) -> tuple[int, int]:
        """(width, height), each rounded down to even (yuv420p needs even sizes)."""
        return 2 * (self.width // 2), 2 * (self.height // 2)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2 for bad arguments, checkpoints or no GL)."""
    cli.setup_cli_logging()
    errors = (OSError, ValueError, RenderError)
    return cli.run(RenderArgs, _render_cli, argv, __doc__, errors=errors)


def _render_cli(args: RenderArgs) -> int:
    if args.depth and not depth_student.is_student_run(args.checkpoint):
        raise ValueError(
            f"depth=true needs a depth student's run (mjx_parkour.distill), and "
            f"{args.checkpoint!r} holds no {depth_student.TEACHER_CONFIG}"
        )
    evaluate.log_to_run_dir(args.checkpoint, "render.log")
    video = args.out is not None or args.gif
    if video:
        check_gl()  # before the minute-long simulation
    rec = simulate(
        args.checkpoint,
        benchmark=args.benchmark,
        num_robots=args.num_robots,
        seconds=args.seconds,
        step=args.step,
        seed=args.seed,
        field_seed=args.field_seed,
        rock_height_scale=args.rock_height_scale,
    )
    png = args.png_path
    for path in (png, args.out):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
    lanes = rec.course.lanes
    course_png(
        rec.course.tiles,
        np.asarray(lanes.start_xy),
        np.asarray(lanes.goal_xy),
        png,
        trajectories_xy=rec.qpos[:, :, :2],
        time_to_goal_s=rec.outcome.time_to_goal_s,
        goal_radius_m=rec.goal_radius_m,
    )
    log.info("wrote %s", png)
    if video:
        _write_video(rec, args)
    return 0


def _write_video(rec: Recording, args: RenderArgs) -> None:
    every = max(1, round(1.0 / (args.fps * rec.ctrl_dt)))
    model = mj_model(rec.course.env.grid, rec.course.env.cfg.robot)
    shown = slice(0, active_steps(rec), every)
    width, height = args.frame_size
    frames = render_frames(model, rec.qpos[: shown.stop], every=every, width=width, height=height)
    if args.depth:
        frames = beside(frames, rec.depth_frames[shown])
    gif_path = (args.out or args.png_path).with_suffix(".gif") if args.gif else None
    count = write_video(frames, 1.0 / (every * rec.ctrl_dt), mp4_path=args.out, gif_path=gif_path)
    written = ", ".join(str(p) for p in (args.out, gif_path) if p is not None)
    log.info("wrote %d frames to %s", count, written)


if __name__ == "__main__":
    sys.exit(main())
