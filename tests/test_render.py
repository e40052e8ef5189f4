"""`qran render`: the animation of the run's episode, the panels show vision's numbers."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import numpy as np
import pytest
from PIL import Image
from test_layout import import_graph

from qran_jax import cli
from qran_jax.tasks.docking import vision
from qran_jax.viz import render, replay

ROOT = Path(__file__).resolve().parents[1]
QUICK = str(ROOT / "configs" / "quickstart.toml")


def test_gif_replays_the_runs_episode(tiny_run, tmp_path, capsys):
    out = tmp_path / "episode.gif"
    assert cli.main(["render", str(tiny_run), "--controller", "qran", "--seed", "0", "--pose",
                     "1", "--every", "7", "--batch", "run", "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "replay matches" in stdout and "x/y/theta of all" in stdout, stdout
    steps = int(np.load(tiny_run / "metrics.npz")["eval_qran_steps"][0, 0, 1])
    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.n_frames == math.ceil(steps / 7) + 1
        assert 600 <= gif.width <= 1200 and 200 <= gif.height <= 450
    assert 5_000 < out.stat().st_size < 5_000_000
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left


def _artist(fig, gid: str):
    (found,) = fig.findobj(lambda a: a.get_gid() == gid)
    return found


def test_camera_panel_shows_visions_numbers(episode):
    views = render.camera_views(episode)
    usable = [t for t in range(episode.steps + 1)
              if views.n_red[t] >= 3 and np.isfinite(views.median[t]).all()]
    assert len(usable) > episode.steps // 2
    for t in (usable[0], usable[len(usable) // 2]):
        fig = render.frame_figure(episode, views, t)
        sensed = vision.sense_camera(
            jax.random.wrap_key_data(episode.image_key[t]), episode.env, episode.pose[t, 3:],
            (episode.cam_pos[t], episode.cam_R[t]), episode.prev_px[t], episode.prev_beta[t])
        median = _artist(fig, "can_median").get_xydata()
        np.testing.assert_array_equal(median[0], np.asarray(sensed.px))  # vision's blob centre
        np.testing.assert_array_equal(median[0], episode.px[t])  # the one the env kept
        (x0, y0), (x1, y1) = _artist(fig, "edge_fit").get_xydata()
        beta = math.radians(float(sensed.obs[2]))  # arctan(b_r), eq. (16)
        assert (y1 - y0) / (x1 - x0) == pytest.approx(math.tan(beta), rel=1e-4, abs=1e-6)
        red = _artist(fig, "edge_pixels").get_offsets()  # the line is the fit of these pixels
        slope, intercept = np.polyfit(red[:, 0], red[:, 1], 1)
        assert slope == pytest.approx((y1 - y0) / (x1 - x0), abs=1e-4)
        assert intercept == pytest.approx(y0, abs=1e-2)
        assert len(_artist(fig, "can_pixels").get_offsets()) == int(views.can_kept[t].sum())
        centre = _artist(fig, "image_centre").get_xydata()[0]
        np.testing.assert_array_equal(centre, [160.0, 120.0])
        body = _artist(fig, "robot").get_xy()[:4].mean(axis=0)
        np.testing.assert_allclose(body, 1e3 * episode.pose[t, :2], atol=1e-6)
        alpha = _artist(fig, "trace_alpha_hat").get_xydata()
        assert alpha.shape == (t + 1, 2) and alpha[-1, 1] == episode.obs[t, 1]
        assert _artist(fig, "trace_q_0").get_xydata().shape[0] == min(t + 1, episode.steps)


def test_strip_png_and_end_marker(tiny_run, tmp_path, episode, capsys):
    out = tmp_path / "strip.png"
    assert cli.main(["render", str(tiny_run), "--batch", "run", "--out", str(out)]) == 0
    with Image.open(out) as png:
        assert png.format == "PNG"
        assert png.height > 3.5 * png.width * 4.1 / 12.6  # 4 frames one below the other
    views = render.camera_views(episode)
    end = render.frame_figure(episode, views, episode.steps)
    assert all(m.get_visible() for m in end.findobj(lambda a: a.get_gid() == "end_marker"))
    before = render.frame_figure(episode, views, episode.steps - 1)
    assert not any(m.get_visible() for m in before.findobj(
        lambda a: a.get_gid() == "end_marker"))


def test_render_from_a_config_linear_ideal_sensing(tmp_path, capsys):
    out = tmp_path / "linear.gif"
    assert cli.main(["render", QUICK, "--controller", "linear", "--seed", "3", "--pose", "1",
                     "--set", "env.sensing=ideal", "--set", "env.t_max=40", "--every", "10",
                     "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "replay matches" not in captured.out and captured.err == ""
    with Image.open(out) as gif:
        assert gif.n_frames == 5  # 40 steps (a time-out): frames 0, 10, 20, 30, 40
    source = replay.load_source(QUICK, ["env.sensing=ideal", "env.t_max=40"])
    episode = replay.replay(source, replay.choose(source, "linear", 3, 1))
    assert episode.steps == 40 and episode.truncated and episode.q is None
    fig = render.frame_figure(episode, render.camera_views(episode), 20)
    assert "ideal sensing" in fig.axes[1].get_title()
    assert not _artist(fig, "can_median").get_xydata().size  # no pixels, no blob median
    # the linear controller of eq. (15) on the observation of each frame
    np.testing.assert_allclose(episode.v_rot, 0.25 * episode.obs[:-1, 1] + 0.35 * episode.obs[:-1, 2],
                               rtol=1e-6)


def test_frame_selection():
    assert render.frame_indices(10, 3) == [0, 3, 6, 9, 10]
    assert render.frame_indices(9, 3) == [0, 3, 6, 9]
    for steps in (1, 99, 100, 457, 1000):
        n = len(render.frame_indices(steps, render.default_every(steps)))
        assert n <= render.MAX_FRAMES and (steps < 99 or n > render.MAX_FRAMES // 2)


def test_mujoco_panel_without_a_backend_says_how(tiny_run, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)  # glfw, and no display to open
    monkeypatch.delenv("DISPLAY", raising=False)
    out = tmp_path / "m.gif"
    assert cli.main(["render", str(tiny_run), "--batch", "run", "--mujoco", "--every", "30",
                     "--out", str(out)]) == 0
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.startswith("qran: note")]
    assert line.startswith("qran: note: no MuJoCo panel")
    assert "MUJOCO_GL=egl" in line and "libosmesa6" in line
    assert out.is_file()


def test_mujoco_panel_shows_each_frames_renders(episode):
    from qran_jax.tasks.docking import mjx_dynamics

    assert render.HEAD_CAMERA == mjx_dynamics.CAMERA
    assert render._scene_path() == mjx_dynamics.XML_PATH
    images = {t: (np.full((24, 32, 3), t, np.uint8), np.full((24, 32, 3), 100 + t, np.uint8))
              for t in (0, 5)}
    frame = render.build_figure(episode, render.camera_views(episode), "", images)
    assert len(frame.fig.axes) == 2 + 4 + 2  # world, camera, 4 traces (Q-RAN), chase, head
    frame.update(5)
    chase, head = frame.fig.axes[-2].get_images()[0], frame.fig.axes[-1].get_images()[0]
    assert chase.get_array()[0, 0, 0] == 5 and head.get_array()[0, 0, 0] == 105
    frame.update(3)  # not rendered: the images of the last rendered frame stay
    assert chase.get_array()[0, 0, 0] == 5


def test_only_the_cli_imports_render():
    importers = {m for m, deps in import_graph().items() if "qran_jax.viz.render" in deps}
    # the command line, the report's strips (drawn by viz/report_figures for qran reproduce)
    assert importers == {"qran_jax.cli", "qran_jax.viz.report_figures"}
