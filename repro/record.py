"""Watch a policy: Table IV evaluation cases as a GIF or MP4, or live in MuJoCo's viewer.

A recorded case is the case of the evaluation (``repro.evaluate``): the same start and goal,
the same evaluation env and seed, and the cases before it run first (unrecorded) so that
LiDAR noise, a function of the case sequence, is the evaluation's too. The policy acts
exactly as it does there (``reset`` at the start, then one action per 0.2 s step).

Each frame is the top-down camera (``top`` in turtlebot3.xml) at 480 x 480, its field of
view narrowed to the arena so that the robot reads, with, drawn on it, the 24 LiDAR rays as
the policy observed them (noisy ranges, along each beam's site axis, drawn from 0.1 m out so
the robot stays visible), the goal circle (the goal radius), the path so far, the robot's
footprint and heading, and a text band below: the policy (wrapped), step, time, action,
reward, return, goals, on the last frame the outcome, and a legend of the drawn colours.

A case of n steps gives n + 1 frames: the start and the state after each step. Frames play
at the real 5 Hz (0.2 s each), ``speedup`` times faster when asked. In a GIF the last frame
of the recording is held 1.5 s longer so the outcome can be read (an MP4 has no hold). A
GIF is a standard one (full frames on one palette, read by ``imageio.v3.imread(path,
index=None)`` in one call); its comment holds what it shows (``gif_provenance``): the
checkpoint's sha256 and each case's steps and outcome, so that a test can tell a GIF that
no longer matches the committed run.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from repro import layout
from repro.schema import REFERENCE_POLICIES

VIEW = 480
"""Side of the rendered top-down view, pixels."""
BAND = 96
"""Height of the text band below the view (480 + 96 = 576, a multiple of 16 for MP4): up to
two lines of label, two of state, one legend."""
CAMERA = "top"
VIEW_HALF_WIDTH = 2.0
"""Half the side of the floor the view shows, m: the arena (walls' inner faces at 1.85 m)
and a band of the walls. The camera's own field of view shows 2.3 m, where the robot is
14 px wide."""
ROBOT_RADIUS = 0.105
"""The footprint circle drawn around the robot, m (TurtleBot3 Burger: 138 x 178 mm)."""
LINE = 16
"""Text line height in the band, px (the 14 px font)."""
FINAL_HOLD_S = 1.5

_RAY = (255, 200, 0)
_RAY_START = 0.1  # m from the LiDAR: the rays leave the robot itself visible
_PATH = (30, 110, 255)
_GOAL = (230, 25, 25)
_HEADING = (0, 200, 80)


@dataclass
class Frame:
    """What one frame shows besides the picture."""

    case: int
    step: int
    action: int | None  # the action of the step that led here (None at the start)
    reward: float | None
    total_reward: float
    goals: int
    outcome: str | None  # success, collision or timeout on a case's last frame
    goal: tuple[float, float]
    scan: np.ndarray  # the 24 ranges the policy observed in this state


@dataclass
class Source:
    """A policy with the task and evaluation seed it is evaluated on, and a label."""

    policy: object
    task: object
    seed: int
    label: str
    checkpoint_sha256: str | None = None  # of the checkpoint the policy was loaded from


def policy_source(
    run: str | Path | None = None,
    checkpoint: int | None = None,
    policy: str | None = None,
    skip: int = 1,
    stage: int | None = None,
    profile: str | None = None,
    eval_skip: int | None = None,
) -> Source:
    """A checkpoint's greedy policy (``run``, ``checkpoint``) or a reference policy
    (``repro.schema.REFERENCE_POLICIES``, held ``skip`` steps).

    ``stage`` and ``profile`` override the task the policy is evaluated on; ``eval_skip``
    the steps a run's policy holds each decision (None: the run's own skip).
    """
    from repro.config import RunConfig

    if run is not None:
        import repro

        if checkpoint is None:
            raise ValueError("--run needs --checkpoint")
        from repro.artifacts import sha256_file

        p = repro.load_policy(run, checkpoint, action_skip=eval_skip)
        config = p.config
        label = f"{config.method} {Path(run).name}, checkpoint {checkpoint}"
        if p.action_skip != config.agent.action_skip:
            label += f", evaluated with skip {p.action_skip}"
        digest = sha256_file(layout.checkpoint_path(run, checkpoint))
        task = with_task_overrides(config.task, stage=stage, profile=profile)
        source = Source(p, task, config.eval_seed, label, digest)
    elif policy in REFERENCE_POLICIES:
        from repro.evaluate import reference_policy

        config = RunConfig()
        task = with_task_overrides(config.task, stage=stage, profile=profile)  # its beam layout
        label = policy.replace("_", " ") + (f", skip {skip}" if skip != 1 else "")
        source = Source(reference_policy(policy, task, skip), task, config.eval_seed, label)
    else:
        choices = " or ".join(REFERENCE_POLICIES)
        raise ValueError(f"unknown policy {policy!r}; choose --run DIR or --policy {choices}")
    if stage is not None:
        source.label += f", stage {stage}"
    if source.task.profile != "ideal":
        source.label += f", profile {source.task.profile}"
    return source


def with_task_overrides(task, stage: int | None = None, profile: str | None = None):
    """``task`` with another stage and/or env profile (``config.derive_task``)."""
    from repro.config import derive_task

    changes = {k: v for k, v in (("stage", stage), ("profile", profile)) if v is not None}
    return derive_task(task, changes) if changes else task


def play(
    source: Source,
    cases: Sequence[int],
    on_frame: Callable[[object, Frame], None],
    env=None,
) -> list[Frame]:
    """Runs the evaluation (``repro.evaluate.evaluate``, every case from 0 on one fresh env)
    up to the last of ``cases``; calls ``on_frame(env, frame)`` for every frame of the cases
    in ``cases``. Returns the last frame of each recorded case."""
    from repro.evaluate import evaluate, make_cases

    wanted = set(cases)
    goals = make_cases(max(wanted) + 1, source.seed)
    finals, total = [], {}

    def on_step(env, case, step, action, ts, outcome):
        if case not in wanted:
            return
        goal = (float(goals[case][0]), float(goals[case][1]))
        scan = np.array(ts.observation["lidar"])
        if step == 0:
            total[case] = 0.0
            frame = Frame(case, 0, None, None, 0.0, 0, None, goal, scan)
        else:
            reward = float(ts.reward)
            total[case] += reward
            reached = env.task.goals_reached
            frame = Frame(case, step, action, reward, total[case], reached, outcome, goal, scan)
        on_frame(env, frame)
        if outcome is not None:
            finals.append(frame)

    evaluate(source.policy, source.task, goals, source.seed, env=env, on_step=on_step)
    return finals


# Drawing.
def world_to_pixel(x, y, z=0.0, camera_height=5.6, size=VIEW, half_width=VIEW_HALF_WIDTH):
    """Pixel (column, row) of world point (x, y, z) in the framed ``top`` camera's square
    image, which shows ``half_width`` m either side of the origin on the floor."""
    half = half_width * (camera_height - z) / camera_height
    return size / 2 * (1 + x / half), size / 2 * (1 - y / half)


def framed_fovy(camera_height: float, half_width: float = VIEW_HALF_WIDTH) -> float:
    """The vertical field of view, degrees, that shows ``half_width`` m of floor."""
    return math.degrees(2 * math.atan(half_width / camera_height))


def wrap(text: str, width: float, measure: Callable[[str], float]) -> list[str]:
    """``text`` broken at spaces into lines no wider than ``width`` (``measure`` gives a
    string's width); a single word wider than that gets a line of its own."""
    lines: list[str] = []
    for word in text.split(" "):
        if lines and measure(f"{lines[-1]} {word}") <= width:
            lines[-1] = f"{lines[-1]} {word}"
        else:
            lines.append(word)
    return lines


class Renderer:
    """Frames of one env: the camera picture plus the drawn overlay and text band."""

    def __init__(self, env, label: str):
        from PIL import ImageFont

        self.label = label
        physics = env.physics
        m = physics.model
        # No multisampling (before the first render creates the GL context): half the
        # software-rendering time, and fewer edge colours for the GIF palette. Visual only.
        m.vis.quality.offsamples = 0
        self.camera_id = m.name2id(CAMERA, "camera")
        self.camera_height = float(m.cam_pos[self.camera_id][2])
        # Narrow the camera to the arena (visual only, like the line above): the model's
        # view wastes a fifth of the frame on the floor outside the walls.
        m.cam_fovy[self.camera_id] = framed_fovy(self.camera_height)
        self.sites = [m.name2id(f"lidar_{k:02d}", "site") for k in range(24)]
        try:
            self.font = ImageFont.load_default(size=14)
        except TypeError:  # Pillow < 10.1: the fixed bitmap font
            self.font = ImageFont.load_default()
        self.path: list[tuple[float, float]] = []

    def _px(self, x, y, z=0.0):
        return world_to_pixel(x, y, z, self.camera_height, VIEW)

    def _render(self, physics, frame: Frame) -> np.ndarray:
        """The camera picture; on a success frame with the marker at the goal just reached
        (the task has already moved it to the next goal), restored after rendering."""
        if frame.outcome != "success":
            return physics.render(VIEW, VIEW, camera_id=self.camera_id)
        import mujoco

        m, d = physics.model.ptr, physics.data.ptr
        moved = d.mocap_pos.copy()
        d.mocap_pos[int(m.body("goal").mocapid[0]), :2] = frame.goal
        mujoco.mj_kinematics(m, d)
        try:
            return physics.render(VIEW, VIEW, camera_id=self.camera_id)
        finally:
            d.mocap_pos[:] = moved
            mujoco.mj_kinematics(m, d)

    def frame(self, env, frame: Frame) -> np.ndarray:
        from PIL import Image, ImageDraw

        physics = env.physics
        if frame.step == 0:
            self.path = []
        x, y = (float(v) for v in physics.robot_position())
        self.path.append((x, y))
        picture = self._render(physics, frame)
        image = Image.new("RGB", (VIEW, VIEW + BAND), (255, 255, 255))
        image.paste(Image.fromarray(picture), (0, 0))
        draw = ImageDraw.Draw(image)

        # LiDAR rays: from each beam's site along its direction, as far as observed.
        data = physics.data
        for k, site in enumerate(self.sites):
            ox, oy, oz = data.site_xpos[site]
            dx, dy = data.site_xmat[site].reshape(3, 3)[:2, 2]
            r, r0 = float(frame.scan[k]), _RAY_START
            draw.line(
                [self._px(ox + r0 * dx, oy + r0 * dy, oz), self._px(ox + r * dx, oy + r * dy, oz)],
                fill=_RAY,
                width=1,
            )
        # Goal: a ring of the goal radius around the marker.
        gx, gy = frame.goal
        radius = float(getattr(env.task, "goal_radius", 0.2))
        (x0, y0), (x1, y1) = self._px(gx - radius, gy + radius), self._px(gx + radius, gy - radius)
        draw.ellipse([x0, y0, x1, y1], outline=_GOAL, width=2)
        # Path so far and heading.
        if len(self.path) > 1:
            draw.line([self._px(px, py) for px, py in self.path], fill=_PATH, width=2)
        # The robot's footprint and heading, so that the robot reads at a glance.
        yaw = physics.robot_yaw()
        tip = (x + 0.25 * math.cos(yaw), y + 0.25 * math.sin(yaw))
        draw.line([self._px(x, y, 0.2), self._px(*tip, 0.2)], fill=_HEADING, width=3)
        (x0, y0), (x1, y1) = (
            self._px(x - ROBOT_RADIUS, y + ROBOT_RADIUS, 0.2),
            self._px(x + ROBOT_RADIUS, y - ROBOT_RADIUS, 0.2),
        )
        draw.ellipse([x0, y0, x1, y1], outline=_HEADING, width=2)

        self._text(draw, frame)
        self._legend(draw)
        return np.asarray(image)

    def _text(self, draw, f: Frame):
        """The label (wrapped: a profile or stage makes it long), then the state."""
        from repro import env as nav
        from repro import schema

        turn = "action -"
        if f.action is not None:
            turn = f"action {f.action} (turn {nav.ANGULAR_VELOCITIES[f.action]:+.2f} rad/s)"
        reward = "-" if f.reward is None else f"{f.reward:+.2f}"
        header = f"{self.label} | case {f.case}, goal ({f.goal[0]:+.1f}, {f.goal[1]:+.1f})"
        state = [
            f"step {f.step:3d}  t {f.step * schema.CONTROL_TIMESTEP:4.1f} s  {turn}",
            f"reward {reward}  return {f.total_reward:+.1f}  goals {f.goals}",
        ]
        if f.outcome is not None:
            state[1] += f"  -> {f.outcome.upper()} at {f.step * schema.CONTROL_TIMESTEP:.1f} s"
        room = BAND // LINE - 1 - len(state)  # the legend takes the last line
        lines = wrap(header, VIEW - 12, self.font.getlength)[:room] + state
        for i, line in enumerate(lines):
            draw.text((6, VIEW + 2 + LINE * i), line, fill=(0, 0, 0), font=self.font)

    def _legend(self, draw):
        """What the drawn colours mean, on the band's last line."""
        y = VIEW + BAND - LINE + 1
        x = 6
        for color, name in (
            (_RAY, "LiDAR rays"),
            (_PATH, "path"),
            (_HEADING, "robot, heading"),
            (_GOAL, "goal (0.2 m radius)"),
        ):
            mid = y + LINE // 2 - 1
            draw.line([(x, mid), (x + 16, mid)], fill=color, width=3)
            draw.text((x + 20, y - 1), name, fill=(0, 0, 0), font=self.font)
            x += 20 + int(self.font.getlength(name)) + 14


# Writing.
def gif_palette(frames: list[np.ndarray], shades: int = 10) -> list[tuple[int, int, int]]:
    """The overlay's colours, black and white, and ``shades`` median-cut colours of the
    scene (first, middle and last frame): 16 colours, so 4 bits per pixel."""
    from PIL import Image

    mosaic = np.concatenate([frames[0], frames[len(frames) // 2], frames[-1]], axis=0)
    scene = Image.fromarray(mosaic).quantize(colors=shades, method=Image.Quantize.MEDIANCUT)
    flat = scene.getpalette()[: 3 * shades]
    fixed = [_RAY, _PATH, _GOAL, _HEADING, (0, 0, 0), (255, 255, 255)]
    return fixed + [tuple(flat[i : i + 3]) for i in range(0, len(flat), 3)]


def gif_provenance(source: Source, finals: list[Frame]) -> dict:
    """What a GIF shows, stored in its comment: the policy, its checkpoint's sha256, and
    each recorded case's steps and outcome (a test compares them with the committed run)."""
    return {
        "label": source.label,
        "checkpoint_sha256": source.checkpoint_sha256,
        "action_skip": source.policy.action_skip,  # held at evaluation
        "cases": [{"case": f.case, "steps": f.step, "outcome": f.outcome} for f in finals],
    }


def read_gif_provenance(path: str | Path) -> dict:
    """``gif_provenance`` as stored in a GIF written by ``write_gif``."""
    from PIL import Image

    with Image.open(path) as im:
        return json.loads(im.info["comment"])


def write_gif(
    path: Path, frames: list[np.ndarray], frame_s: float, provenance: dict | None = None
) -> None:
    """A standard looping GIF: every frame a full picture on one shared 16-colour palette,
    no dithering (flat overlay colours stay exact), no transparency. Pillow stores each
    frame after the first as the rectangle that changed, so the file stays small, and any
    reader gets frames of one shape and mode."""
    from PIL import Image

    colors = gif_palette(frames)
    table = [c for rgb in colors for c in rgb]
    reference = Image.new("P", (1, 1))
    reference.putpalette(table)
    paletted = [
        Image.fromarray(f).quantize(palette=reference, dither=Image.Dither.NONE) for f in frames
    ]
    ms = max(20, int(round(frame_s * 100)) * 10)  # GIF delays are in 1/100 s
    durations = [ms] * len(paletted)
    durations[-1] += int(FINAL_HOLD_S * 1000)
    extra = {} if provenance is None else {"comment": json.dumps(provenance, sort_keys=True)}
    with _replacing(path, ".gif") as tmp:
        paletted[0].save(
            tmp,
            format="GIF",
            save_all=True,
            append_images=paletted[1:],
            duration=durations,
            loop=0,
            disposal=1,
            optimize=True,  # Pillow drops unused palette entries: about 40% smaller
            **extra,
        )


@contextlib.contextmanager
def _replacing(path: Path, suffix: str):
    """A temp file of its own beside ``path`` (two writers never share one), renamed onto
    ``path`` when the block succeeds and removed when it fails."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{suffix}")
    os.close(fd)
    try:
        yield Path(name)
        os.replace(name, path)
    except BaseException:
        Path(name).unlink(missing_ok=True)
        raise


def write_mp4(path: Path, frames: list[np.ndarray], fps: float) -> None:
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError as e:
        raise RuntimeError(
            f"writing MP4 needs imageio-ffmpeg ({e}): pip install 'repro-lidar-nav[mp4]', "
            "or write a .gif"
        ) from None
    with (
        _replacing(path, ".mp4") as tmp,
        imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=16) as writer,
    ):
        for f in frames:
            writer.append_data(f)


def record(
    source: Source, cases: Sequence[int], out: str | Path, speedup: float = 1.0
) -> list[Frame]:
    """Writes the cases' frames to ``out`` (.gif or .mp4); returns each case's last frame."""
    from repro import schema

    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"output must end in .gif or .mp4, got {out.name!r}")
    if not speedup > 0:
        raise ValueError(f"speedup must be > 0, got {speedup!r}")
    from repro.evaluate import make_env

    env = make_env(source.task, source.seed)
    renderer = Renderer(env, source.label)
    frames: list[np.ndarray] = []
    finals = play(source, cases, lambda e, f: frames.append(renderer.frame(e, f)), env=env)
    frame_s = schema.CONTROL_TIMESTEP / speedup
    if suffix == ".gif":
        write_gif(out, frames, frame_s, gif_provenance(source, finals))
    else:
        write_mp4(out, frames, 1.0 / frame_s)
    return finals


# The live viewer.
def view(
    source: Source, cases: Sequence[int], speedup: float = 1.0, keep_open: bool = True
) -> list[Frame]:
    """Plays the cases in MuJoCo's passive viewer at 5 Hz x ``speedup``, LiDAR rays on and
    the text of a recording in a corner. With ``keep_open`` the window stays, showing the
    last state, until it is closed. Returns the last frame of each case played."""
    import threading

    import mujoco
    import mujoco.viewer

    from repro import schema
    from repro.evaluate import make_env

    env = make_env(source.task, source.seed)
    model, data = env.physics.model.ptr, env.physics.data.ptr
    period = schema.CONTROL_TIMESTEP / speedup
    before = set(threading.enumerate())
    # The panels start hidden (Tab and Shift+Tab show them), the view from the top camera.
    viewer = mujoco.viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
    finals: list[Frame] = []
    try:
        with viewer.lock():
            viewer.opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 1
            viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            viewer.cam.fixedcamid = model.camera(CAMERA).id
        last = [time.monotonic()]

        def on_frame(_env, frame: Frame):
            if not viewer.is_running():
                raise KeyboardInterrupt
            if hasattr(viewer, "set_texts"):
                viewer.set_texts((None, None, source.label, _status(frame)))
            viewer.sync()
            wait = period - (time.monotonic() - last[0])
            if wait > 0:
                time.sleep(wait)
            last[0] = time.monotonic()

        finals = play(source, cases, on_frame, env=env)
        if keep_open and viewer.is_running():
            print("done; close the viewer window to exit", file=sys.stderr)
            while viewer.is_running():
                time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
        # The viewer renders on its own (daemon) thread: let it finish before the model
        # and data it draws are freed, or the interpreter's exit can crash.
        for thread in set(threading.enumerate()) - before:
            thread.join(timeout=5)
    return finals


def _status(f: Frame) -> str:
    from repro import env as nav

    action = "-" if f.action is None else f"{f.action} ({nav.ANGULAR_VELOCITIES[f.action]:+.2f})"
    reward = "-" if f.reward is None else f"{f.reward:+.2f}"
    text = (
        f"case {f.case}  step {f.step}  action {action}  reward {reward}  "
        f"return {f.total_reward:+.1f}  goals {f.goals}"
    )
    return text + (f"  {f.outcome.upper()}" if f.outcome else "")
