"""`repro record`: a real GIF (and MP4) of a Table IV evaluation case, decoded back."""

from pathlib import Path

import imageio.v3 as iio
import pandas as pd
import pytest
from PIL import Image, ImageFont

from repro.__main__ import main
from repro.record import BAND, VIEW, read_gif_provenance, world_to_pixel, wrap

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "data" / "runs" / "dqn_gru" / "seed0"


def gif_frames(path):
    """The frames as any reader gets them: imageio, in one call (a standard GIF: every frame
    of one shape and mode), and the delays."""
    frames = iio.imread(path, index=None)
    with Image.open(path) as im:
        durations = []
        for i in range(im.n_frames):
            im.seek(i)
            durations.append(im.info["duration"])
    return list(frames), durations


def red_near(frame, x, y, radius=10):
    """Pixels of the goal's red within `radius` pixels of world point (x, y)."""
    u, v = (int(round(c)) for c in world_to_pixel(x, y))
    patch = frame[v - radius : v + radius, u - radius : u + radius].astype(int)
    return int(((patch[..., 0] > 180) & (patch[..., 1] < 80) & (patch[..., 2] < 80)).sum())


def test_a_checkpoint_case_as_gif_matches_the_recorded_evaluation(tmp_path, capsys):
    out = tmp_path / "case0.gif"
    assert main(["record", "--run", str(RUN), "--checkpoint", "3000", "--out", str(out)]) == 0
    recorded = pd.read_csv(RUN / "eval_3000.csv").iloc[0]
    frames, durations = gif_frames(out)
    # One frame at the start and one after each 0.2 s step, played at 5 Hz (the last held).
    assert len(frames) == recorded["steps"] + 1
    assert frames[0].shape == (VIEW + BAND, VIEW, 3) and VIEW >= 480
    assert set(durations[:-1]) == {200} and durations[-1] > 200
    # The goal marker (and its ring) is red at the goal's pixel, from the first frame on;
    # on the last (success) frame too, although the task has already moved the marker on.
    goal = recorded["goal_x"], recorded["goal_y"]
    assert red_near(frames[0], *goal) > 50
    assert red_near(frames[-1], *goal) > 50
    assert red_near(frames[0], 1.0, 1.0) == 0  # and not everywhere
    # The path is drawn: blue pixels appear as the robot moves.
    blue = [((f[..., 2] > 200) & (f[..., 0] < 80)).sum() for f in frames[:: len(frames) // 4]]
    assert blue[0] < blue[-1]
    # The printed outcome is the recorded evaluation's (read from the committed CSV, which
    # a retrained grid changes: 44 steps in the first reproduction, 45 in the second).
    assert recorded["success"] == 1
    assert f"success after {int(recorded['steps'])} steps" in capsys.readouterr().out
    # The GIF says what it shows: the checkpoint (by its sha256) and the case's outcome.
    told = read_gif_provenance(out)
    manifest = pd.read_json(RUN / "manifest.json", typ="series")
    assert told["checkpoint_sha256"] == manifest["files"]["checkpoint_3000.pt"]["sha256"]
    assert told["cases"] == [{"case": 0, "steps": int(recorded["steps"]), "outcome": "success"}]


def test_a_long_header_wraps_inside_the_frame():
    font = ImageFont.load_default(size=14)
    text = "dqn_gru_skip seed0, checkpoint 3000, stage 3, profile ros_gazebo | case 12, goal"
    lines = wrap(text, VIEW - 12, font.getlength)
    assert len(lines) == 2 and " ".join(lines) == text
    assert all(font.getlength(line) <= VIEW - 12 for line in lines)
    assert wrap("short", VIEW, font.getlength) == ["short"]


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_the_heading_rule_case_matches_its_evaluation(tmp_path, capsys, suffix):
    from repro.agents.policy import HeadingRule
    from repro.config import RunConfig
    from repro.evaluate import evaluate, make_cases

    config = RunConfig()
    cases = make_cases(8, config.eval_seed)
    results, _ = evaluate(HeadingRule(5), config.task, cases, config.eval_seed)
    steps = int(results["steps"].iloc[7])  # a short case, after 7 played unrecorded

    out = tmp_path / f"rule{suffix}"
    argv = ["record", "--policy", "heading_rule", "--skip", "5", "--case", "7", "--out", str(out)]
    assert main(argv + ["--speedup", "2"]) == 0
    assert f"case 7: success after {steps} steps" in capsys.readouterr().out
    if suffix == ".gif":
        frames, durations = gif_frames(out)
        assert set(durations[:-1]) == {100}  # --speedup 2
    else:
        import imageio.v2 as imageio

        with imageio.get_reader(out, format="FFMPEG") as reader:
            frames = [frame for frame in reader]  # nframes is inf: no list(reader)
            assert reader.get_meta_data()["fps"] == pytest.approx(10.0)
    assert len(frames) == steps + 1
    assert frames[0].shape[0] >= 480 and frames[0].shape[1] >= 480


def test_bad_record_arguments_exit_2(tmp_path, capsys):
    for argv, expected in [
        (["--run", str(RUN), "--out", str(tmp_path / "a.gif")], "--checkpoint"),
        (["--policy", "heading_rule", "--out", str(tmp_path / "a.png")], ".gif or .mp4"),
        (["--policy", "heading_rule", "--checkpoint", "5", "--out", "a.gif"], "--run"),
        # Unknown to this env, with profiles (repro.env's) or without them.
        (["--policy", "heading_rule", "--profile", "no_such", "--out", "a.gif"], "profile"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            main(["record", *argv])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0]
    assert not list(tmp_path.iterdir())


def test_the_view_is_framed_on_the_arena_so_the_robot_reads():
    from repro.record import ROBOT_RADIUS
    from repro.schema import ARENA_HALF_WIDTH

    left, _ = world_to_pixel(-ARENA_HALF_WIDTH, 0)
    right, _ = world_to_pixel(ARENA_HALF_WIDTH, 0)
    assert right - left >= 0.9 * VIEW and left >= 0 and right <= VIEW  # walls inside, near edges
    footprint = world_to_pixel(ROBOT_RADIUS, 0, 0.2)[0] - world_to_pixel(-ROBOT_RADIUS, 0, 0.2)[0]
    assert footprint >= 24  # px across the drawn footprint


def test_two_writers_of_one_gif_never_share_a_temp_file(tmp_path, monkeypatch):
    import numpy as np
    from PIL import Image

    from repro import record as rec

    names = []
    save = Image.Image.save

    def spy(self, fp, *a, **k):
        names.append(str(fp))
        return save(self, fp, *a, **k)

    monkeypatch.setattr(Image.Image, "save", spy)
    frames = [np.full((8, 8, 3), v, dtype=np.uint8) for v in (0, 255)]
    out = tmp_path / "x.gif"
    rec.write_gif(out, frames, 0.2)
    rec.write_gif(out, frames, 0.2)
    assert len(set(names)) == 2 and str(out) + ".tmp" not in names
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.gif"]  # no temp file left
