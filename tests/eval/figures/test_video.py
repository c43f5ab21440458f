"""Videos from traces: MP4 and GIF read back with the expected frame count, the frame drawn
from a trace file equals the env's own render, timing, file safety, the CLI."""

import subprocess
import sys

import imageio.v2 as imageio
import imageio.v3 as iio
import numpy as np
import pytest
from helpers.scenes import short_scenario

from hmrcs_marl.cli.main import main
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.rendering import FRAME_SIZE
from hmrcs_marl.envs.trace import load_trace, save_trace
from hmrcs_marl.eval.figures.video import video_fps, video_rows, write_video
from hmrcs_marl.fileio import OutputError
from hmrcs_marl.style import MODE_COLOURS


@pytest.fixture(scope="module")
def trace_file(tmp_path_factory):
    """A 20-step paper_experiment episode (UWB noise) with a DDM human, saved."""
    env = hmrcs_v0.parallel_env(scenario="paper_experiment", human="ddm", max_cycles=20,
                                record_trace=True)
    env.reset(seed=1)
    while env.agents:
        env.step({a: 1 for a in env.agents})
    path = tmp_path_factory.mktemp("video") / "trace.npz"
    save_trace(path, env.trace())  # (stepped by hand: no supervisor in the header)
    return path


def test_video_rows_and_fps_follow_the_speed():
    np.testing.assert_array_equal(video_rows(10), np.arange(10))  # real time: every row
    np.testing.assert_array_equal(video_rows(10, 3), [0, 3, 6, 9])
    np.testing.assert_array_equal(video_rows(10, 4), [0, 4, 8, 9])  # the last row is last
    np.testing.assert_array_equal(video_rows(10, 0.5), np.arange(10))
    assert video_fps(0.05) == 20 and video_fps(0.05, 4) == 20 and video_fps(0.05, 0.5) == 10
    for bad in (0, -1, float("nan"), float("inf"), True, "2"):
        with pytest.raises(ValueError, match="--speed: expected a positive number"):
            video_rows(10, bad)


def test_mp4_reads_back_with_the_expected_frames_and_rate(trace_file, tmp_path):
    trace = load_trace(trace_file)
    out = tmp_path / "run.mp4"
    n = write_video(trace, out, speed=0.5, progress=False)  # every row, at 10 per second
    assert n == len(video_rows(21, 0.5)) == 21
    reader = imageio.get_reader(out, format="FFMPEG")
    meta = reader.get_meta_data()
    assert reader.count_frames() == 21
    assert meta["fps"] == 10 and tuple(meta["size"]) == FRAME_SIZE
    reader.close()


def test_gif_reads_back_with_the_expected_frames_and_duration(trace_file, tmp_path):
    trace = load_trace(trace_file)
    out = tmp_path / "run.gif"
    assert write_video(trace, out, speed=4, progress=False) == 6  # rows 0, 4, ..., 20
    frames = iio.imread(out, index=None)
    assert frames.shape == (6, FRAME_SIZE[1], FRAME_SIZE[0], 3)
    assert iio.immeta(out)["duration"] == 50  # 20 frames per second
    assert not np.array_equal(frames[0], frames[-1])  # the robots moved


def test_a_frame_from_the_trace_file_is_the_envs_own_render(trace_file):
    """Rendering from a trace needs no simulation: the frame drawn from the saved file is
    the env's rgb_array render at that step, pixel for pixel."""
    from hmrcs_marl.envs.rendering import Renderer

    env = hmrcs_v0.parallel_env(scenario="paper_experiment", human="ddm", max_cycles=20,
                                render_mode="rgb_array")
    env.reset(seed=1)
    for _ in range(12):
        env.step({a: 1 for a in env.agents})
    live = env.render()
    trace = load_trace(trace_file)
    from_file = Renderer(trace).draw(trace, 12)
    assert live.shape == (FRAME_SIZE[1], FRAME_SIZE[0], 3)
    np.testing.assert_array_equal(from_file, live)


def test_the_robots_are_drawn_in_their_modes_colour(trace_file):
    """Every step of the trace ran OT: its colour (the legend's) is on the robots and their
    trails in the scene, the KT colour nowhere in it."""
    from matplotlib.colors import to_rgb

    from hmrcs_marl.envs.rendering import Renderer

    trace = load_trace(trace_file)
    frame = Renderer(trace).draw(trace, 18).astype(int)
    frame = frame[60:440, 60:545]  # the scene, without the legend (see Renderer)

    def pixels(name):
        rgb = np.round(np.array(to_rgb(MODE_COLOURS[name])) * 255).astype(int)
        return int((np.abs(frame - rgb).sum(axis=-1) <= 3).sum())

    assert pixels("OT") > 3 * pixels("KT") + 100


def test_video_file_rules(trace_file, tmp_path, capsys):
    out = tmp_path / "run.gif"
    assert main(["render", str(trace_file), "--video", str(out), "--speed", "8",
                 "--quiet"]) == 0
    assert "run.gif: 4 frames" in capsys.readouterr().out  # rows 0, 8, 16, 20
    assert len(iio.imread(out, index=None)) == 4
    before = out.read_bytes()
    assert main(["render", str(trace_file), "--video", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hmrcs render: error: ") and "--force" in err
    assert out.read_bytes() == before
    assert main(["render", str(trace_file), "--video", str(out), "--speed", "8", "--force",
                 "--quiet"]) == 0
    for bad, said in ((["--video", str(tmp_path / "run.avi")], "expected a .mp4 or .gif"),
                      (["--video", str(trace_file)], "trace"),
                      (["--video", str(tmp_path / "no" / "x.mp4")], "no such folder"),
                      (["--video", str(tmp_path / "y.mp4"), "--speed", "0"], "--speed")):
        assert main(["render", str(trace_file), *bad, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert said in err and err.count("\n") == 1, err
    (tmp_path / "bad.npz").write_text("no")
    assert main(["render", str(tmp_path / "bad.npz"), "--video", str(tmp_path / "z.gif")]) == 2
    assert "bad.npz: not a trace file" in capsys.readouterr().err
    assert not (tmp_path / "z.gif").exists()
    with pytest.raises(OutputError, match="is the input file"):
        write_video(load_trace(trace_file), trace_file.with_suffix(".mp4"), protect=[
            trace_file.with_suffix(".mp4")])


def test_eval_video_renders_the_first_seed(tmp_path, capsys):
    scenario = short_scenario(tmp_path, seconds=0.5)  # 10 steps
    out = tmp_path / "eval.mp4"
    assert main(["eval", "--scenario", str(scenario), "--seeds", "3,4", "--video", str(out),
                 "--trace", str(tmp_path / "tr")]) == 0
    reader = imageio.get_reader(out, format="FFMPEG")
    assert reader.count_frames() == 11
    reader.close()
    # the same frames as hmrcs render of the first seed's trace
    again = tmp_path / "again.mp4"
    assert main(["render", str(tmp_path / "tr" / "trace_seed3.npz"), "--video", str(again),
                 "--quiet"]) == 0
    assert again.read_bytes() == out.read_bytes()


def test_without_the_video_extra_the_cli_imports_and_says_what_to_install(trace_file,
                                                                          tmp_path):
    code = f"""
import sys
class _WithoutVideo:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in ("imageio", "imageio_ffmpeg"):
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, _WithoutVideo())
from hmrcs_marl.cli.main import main
sys.exit(main(["render", {str(trace_file)!r}, "--video", {str(tmp_path / "x.mp4")!r}]))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2
    assert "needs imageio: pip install 'hmrcs-marl[video]'" in res.stderr
    assert not (tmp_path / "x.mp4").exists()
