"""Animations of an episode: GIF and MP4 with one frame per ``every`` policy steps."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scenarios.closed_loop import run_episode
from scenarios.render import write_animation, write_gif
from scenarios.spec import load_scenario


@pytest.fixture(scope="module")
def episode():
    sc = replace(load_scenario("crossing_straight"), duration=3.0)
    return run_episode(sc, "lqr", seed=0)


def _expected_frames(ep, every):
    steps = list(range(0, len(ep.t), every))
    return len(steps) + (steps[-1] != len(ep.t) - 1)


def test_gif_has_one_frame_per_stride(episode, tmp_path):
    from PIL import Image

    p = write_gif(episode, tmp_path / "a.gif", every=4, dpi=40, size=4.0)
    with Image.open(p) as im:
        assert im.n_frames == _expected_frames(episode, 4)
        assert im.size == (160, 160)


def test_mp4_frames_size_and_rate(episode, tmp_path):
    ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="MP4 needs the video extra")
    p = write_animation(episode, tmp_path / "a.mp4", every=5, dpi=40, size=4.0)
    reader = ffmpeg.read_frames(str(p))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8) for f in reader]
    assert meta["size"] == (160, 160) and meta["fps"] == pytest.approx(2.0)
    assert len(frames) == _expected_frames(episode, 5)
    assert frames[0].size == 160 * 160 * 3 and frames[0].std() > 5  # a picture, not a blank


def test_bad_animation_requests(episode, tmp_path):
    with pytest.raises(ValueError, match=".gif or .mp4"):
        write_animation(episode, tmp_path / "a.avi")
    with pytest.raises(ValueError, match="every"):
        write_animation(episode, tmp_path / "a.gif", every=0)
    with pytest.raises(ValueError, match="write_animation"):
        write_gif(episode, tmp_path / "a.mp4")


def test_mp4_without_imageio_ffmpeg_fails_before_the_episode(tmp_path, monkeypatch, capsys):
    import sys

    from scenarios.cli import main

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import raises ImportError
    assert main(["demo", "--mp4", "--out", str(tmp_path)]) == 2
    assert "imageio-ffmpeg" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing was run or written


def test_single_frame_and_summary_plot(episode, tmp_path):
    from PIL import Image

    from scenarios.render import summary_plot, write_frame

    p = write_frame(episode, 10, tmp_path / "sub" / "f.png", dpi=50)
    with Image.open(p) as im:
        assert im.size == (300, 300)
    fig = summary_plot(episode, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 10_000 and len(fig.axes) >= 3
