"""``qran render``: one evaluation episode (``replay``), drawn frame by frame.

``camera_views`` recomputes each frame's image from ``docking.vision`` (the samples, their pixels,
the dropped ones, the blob median, the edge fit of eqs. 16-17, the servo step of eqs. 18-19);
``frame_figure`` draws one frame (world from above, camera image, traces; optionally MuJoCo's
own render of the scene) and ``write`` writes the animation (GIF, a PNG frame strip, or MP4).

Units: poses in the ``Episode`` are SI (m, rad) as the dynamics report them; the figures draw the
world in mm, angles in deg and the image in pixels (u right, v down; docs/conventions.md).
"""

from __future__ import annotations

import contextlib
import math
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

from qran_jax.run import config as cfg_mod
from qran_jax.run import cpu_tuning
from qran_jax.run.atomic import atomic_file
from qran_jax.tasks import docking
from qran_jax.tasks.docking import vision
from qran_jax.viz import plots
from qran_jax.viz.replay import Choice, Episode, Source

matplotlib.use("Agg")  # headless (plots sets it too); figures are never shown

from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Polygon, Rectangle  # noqa: E402

MAX_FRAMES = 100  # the default --every keeps an animation at this many frames or fewer
STRIP_FRAMES = 4  # frames of a .png strip
DPI = 72  # animation frames: 12.6 x 4.1 in -> about 907 x 295 px
STRIP_DPI = 80
END_HOLD_MS = 1500  # the last frame of a GIF stays this long
# Geometry that EnvParams does not hold, from assets/docking.xml: the chassis' half-width (its
# half-length is front_offset_m) and the table's depth from its edge.
CHASSIS_HALF_WIDTH_M = 0.19
TABLE_DEPTH_M = 0.8
FOV_RAY_MM = 900.0  # length of the drawn field-of-view rays
HEAD_CAMERA = "head"  # the head camera of assets/docking.xml (docking.mjx_dynamics.CAMERA)
FAILURE_NAMES = {docking.FAIL_COLLISION: "table collision", docking.FAIL_LOST: "can lost",
                 docking.FAIL_ALPHA: "|alpha_hat| > limit", docking.FAIL_BETA: "|beta_hat| > limit"}
MUJOCO_HINT = ("set MUJOCO_GL=egl on a GPU host (NVIDIA driver with EGL), or MUJOCO_GL=osmesa "
               "with the Debian package libosmesa6 (apt-get install libosmesa6)")


# ---------------------------------------------------------------------------------------------
# The camera's view of each frame (docking.vision).


class CameraViews(NamedTuple):
    """Each frame's image, [F, ...] arrays in pixels (u right, v down), from ``docking.vision``.

    ``*_uv`` is the true projection of the samples (no noise); ``*_px`` the detected pixel index
    (noise, quantization); ``*_kept`` the samples detected; ``*_dropped`` those in the image but
    missed by the colour threshold (dropout). ``median`` is the blob centre (x_o, y_o) (NaN: can
    lost); ``b_r``, ``a_r`` the edge fit of eqs. (16)-(17) over ``n_red`` red pixels;
    ``beta_hat`` = arctan(b_r) deg (the previous beta_hat with fewer than 2 red pixels);
    ``servo`` (dPan, dTilt) deg of eqs. (18)-(19). ``*_in_view``: the true projection is in
    front of the camera and inside the image (what ideal sensing draws).
    """

    can_uv: np.ndarray
    can_px: np.ndarray
    can_kept: np.ndarray
    can_dropped: np.ndarray
    can_in_view: np.ndarray
    edge_uv: np.ndarray
    edge_px: np.ndarray
    edge_kept: np.ndarray
    edge_dropped: np.ndarray
    edge_in_view: np.ndarray
    median: np.ndarray
    b_r: np.ndarray
    a_r: np.ndarray
    n_red: np.ndarray
    beta_hat: np.ndarray
    servo: np.ndarray


def _inside(params: docking.EnvParams, uv: jax.Array) -> jax.Array:
    size = jnp.array([params.camera_width, params.camera_height], uv.dtype)
    return jnp.all((uv >= 0) & (uv < size), axis=-1)


@cpu_tuning.jit
def _camera_views(params: docking.EnvParams, keys: jax.Array, cam_pos: jax.Array, cam_R: jax.Array,
                  prev_px: jax.Array, prev_beta: jax.Array) -> CameraViews:
    """``vision.sense_camera``'s steps for every frame, keeping the intermediate quantities."""
    n_can = params.n_can_heights * params.n_can_angles

    def one(key, pos, rot, prev, beta0):
        # As sense_camera: one pixelize call over the can's and the stripe's samples together.
        points = jnp.concatenate([vision.can_points(params, pos), vision.stripe_points(params)])
        uv, in_front = vision.project(points, pos, rot, params)
        px, kept = vision.pixelize(jax.random.wrap_key_data(key), uv, in_front, params)
        dropped = in_front & _inside(params, px) & ~kept
        in_view = in_front & _inside(params, uv)
        median = vision.blob_center(px[:n_can], kept[:n_can])
        b_r, a_r = vision.edge_slope(px[n_can:], kept[n_can:])
        n_red = jnp.sum(kept[n_can:])
        beta = jnp.where(n_red >= 2, jnp.rad2deg(jnp.arctan(b_r)), beta0)
        centre = jnp.where(jnp.any(kept[:n_can]), median, prev)
        servo = vision.servo_delta(centre, prev, params)
        return CameraViews(uv[:n_can], px[:n_can], kept[:n_can], dropped[:n_can],
                           in_view[:n_can], uv[n_can:], px[n_can:], kept[n_can:],
                           dropped[n_can:], in_view[n_can:], median, b_r, a_r, n_red, beta,
                           servo)

    return jax.vmap(one)(keys, cam_pos, cam_R, prev_px, prev_beta)


def camera_views(episode: Episode) -> CameraViews:
    """Every frame's image of ``episode`` (host arrays, leading axis = frame)."""
    n = episode.steps + 1
    # Padded to t_max + 1 frames (copies of the last), so one compile serves every episode.
    pad = max(int(episode.env.t_max) + 1, n)
    inputs = [np.concatenate([a, np.repeat(a[-1:], pad - n, axis=0)]) for a in (
        episode.image_key, episode.cam_pos, episode.cam_R, episode.prev_px, episode.prev_beta)]
    # A float64 run (ran.dtype) senses in float64: recompute its images in that precision.
    wide = episode.cam_pos.dtype == np.float64
    with jax.enable_x64(True) if wide else contextlib.nullcontext():
        out = jax.device_get(_camera_views(episode.env, *(jnp.asarray(a) for a in inputs)))
    return CameraViews(*(np.asarray(a)[:n] for a in out))


# ---------------------------------------------------------------------------------------------
# Drawing.


def _rotate(points: np.ndarray, theta: float, origin: np.ndarray) -> np.ndarray:
    """Robot-frame points [N, 2] (mm) at heading ``theta`` (rad) about ``origin`` [2] (mm)."""
    c, s = math.cos(theta), math.sin(theta)
    return points @ np.array([[c, s], [-s, c]]) + origin


def frame_indices(steps: int, every: int) -> list[int]:
    """Frames 0, every, 2 every, ... and the last, ``steps`` (``ceil(steps / every) + 1``)."""
    ts = list(range(0, steps + 1, every))
    return ts if ts[-1] == steps else ts + [steps]


def default_every(steps: int, max_frames: int = MAX_FRAMES) -> int:
    """The smallest step between frames that keeps an episode at ``max_frames`` frames or fewer."""
    return max(1, math.ceil(steps / max(max_frames - 1, 1)))


def _world_limits(episode: Episode) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y limits (mm) covering the path, the robot's footprint, the can and the stripe,
    with room above for the legend."""
    env = episode.env
    xy = 1e3 * episode.pose[:, :2]
    reach = 1e3 * max(float(env.front_offset_m), CHASSIS_HALF_WIDTH_M) + 150.0
    half = 500.0 * float(env.stripe_length_m)
    x0, x1 = min(xy[:, 0].min() - reach, -300.0), max(xy[:, 0].max() + reach, 250.0)
    y0, y1 = min(xy[:, 1].min() - reach, -half - 50.0), max(xy[:, 1].max() + reach, half + 50.0)
    return (x0, x1), (y0, y1 + 0.3 * (y1 - y0))


def _data_limits(values: np.ndarray, min_span: float) -> tuple[float, float]:
    """Limits around the finite ``values`` with a margin, at least ``min_span`` wide."""
    values = values[np.isfinite(values)]
    lo, hi = (float(values.min()), float(values.max())) if values.size else (0.0, 0.0)
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * min_span, mid + 0.5 * min_span
    pad = 0.08 * (hi - lo)
    return lo - pad, hi + pad


class _World:
    """Panel 1: the world from above (mm): table, stripe, can, goal box, robot, path, start."""

    def __init__(self, ax, episode: Episode):
        env = episode.env
        self.ep, self.ax = episode, ax
        edge = -1e3 * float(env.can_to_edge_m)
        half = 500.0 * float(env.stripe_length_m)
        ax.add_patch(Rectangle((edge, -half), 1e3 * TABLE_DEPTH_M, 2 * half, color="0.85",
                               zorder=0, label="table"))
        ax.add_patch(Rectangle((edge, -half), max(1e3 * float(env.stripe_width_m), 12.0),
                               2 * half, color="tab:red", zorder=1, label="red stripe"))
        ax.add_patch(Circle((0.0, 0.0), 500.0 * float(env.can_diameter_m), color="tab:green",
                            zorder=5, label="can"))
        start = episode.pose[0]
        ax.plot(1e3 * start[0], 1e3 * start[1], marker="o", ms=5, mfc="none", color="0.3",
                ls="none", label="start pose")
        tip = 1e3 * start[:2] + 300.0 * np.array([math.cos(start[2]), math.sin(start[2])])
        ax.annotate("", xy=tuple(tip), xytext=tuple(1e3 * start[:2]),
                    arrowprops=dict(arrowstyle="->", color="0.3", lw=0.8))
        (self.path,) = ax.plot([], [], color="tab:blue", lw=1.2, label="path (axle)", gid="path")
        self.fov = ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, fc="gold", alpha=0.3,
                                        lw=0, zorder=2, label="camera view"))
        self.body = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc="0.35", ec="black",
                                         alpha=0.6, zorder=3, label="robot", gid="robot"))
        (self.heading,) = ax.plot([], [], color="black", lw=1.2, zorder=4)
        (self.gripper,) = ax.plot([], [], marker=".", color="black", ms=4, ls="none", zorder=6)
        self.goal_box = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fill=False,
                                             ec="tab:purple", lw=1.0, zorder=6,
                                             label="goal box (gripper centre)"))
        self.text = ax.text(0.02, 0.02, "", transform=ax.transAxes, fontsize=6.5, va="bottom")
        xlim, ylim = _world_limits(episode)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title("world from above", fontsize=9)
        ax.legend(loc="upper left", fontsize=5.5, ncols=3, framealpha=0.7)
        ax.grid(alpha=0.3)
        self.errors = np.asarray(jax.vmap(lambda q: docking.grasp_errors(env, q))(
            jnp.asarray(episode.pose)))
        self.dynamic = [self.path, self.fov, self.body, self.heading, self.gripper, self.goal_box,
                        self.text]

    def update(self, t: int) -> None:
        env, pose = self.ep.env, self.ep.pose
        xy = 1e3 * pose[:, :2]
        x, y, theta, pan = 1e3 * pose[t, 0], 1e3 * pose[t, 1], pose[t, 2], pose[t, 3]
        self.path.set_data(xy[:t + 1, 0], xy[:t + 1, 1])
        front, half_w = 1e3 * float(env.front_offset_m), 1e3 * CHASSIS_HALF_WIDTH_M
        box = np.array([[-front, -half_w], [front, -half_w], [front, half_w], [-front, half_w]])
        self.body.set_xy(_rotate(box, theta, np.array([x, y])))
        reach = 1e3 * float(env.gripper_reach_m)
        tip = _rotate(np.array([[0.0, 0.0], [reach, 0.0]]), theta, np.array([x, y]))
        self.heading.set_data(tip[:, 0], tip[:, 1])
        self.gripper.set_data([tip[1, 0]], [tip[1, 1]])
        cam = 1e3 * self.ep.cam_pos[t, :2]
        half_fov = 0.5 * math.radians(float(env.fov_deg))
        yaw = theta + pan
        rays = [cam + FOV_RAY_MM * np.array([math.cos(yaw + a), math.sin(yaw + a)])
                for a in (-half_fov, half_fov)]
        self.fov.set_xy(np.stack([cam, *rays]))
        lon, lat = 1e3 * float(env.goal_longitudinal_tol_m), 1e3 * float(env.goal_lateral_tol_m)
        goal = np.array([[-lon, -lat], [lon, -lat], [lon, lat], [-lon, lat]])
        self.goal_box.set_xy(_rotate(goal, theta, np.zeros(2)))
        e_lon, e_lat = 1e3 * self.errors[t]
        self.text.set_text(f"heading {math.degrees(theta):+.1f}, pan {math.degrees(pan):+.1f}, "
                           f"tilt {math.degrees(pose[t, 4]):.1f} deg\n"
                           f"can - gripper: e_lon {e_lon:+.0f}, e_lat {e_lat:+.0f} mm")


class _Camera:
    """Panel 2: the 320 x 240 image as the simulation senses it (eqs. 16-19)."""

    def __init__(self, ax, episode: Episode, views: CameraViews):
        env = episode.env
        self.ep, self.views, self.ax = episode, views, ax
        self.ideal = env.sensing == "ideal"
        w, h = env.camera_width, env.camera_height
        ax.set_facecolor("0.93")
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        self.centre = np.asarray(vision.image_center(env))
        ax.plot([self.centre[0]], [self.centre[1]], marker="+", ms=14, mew=1.0, color="black",
                ls="none", label="image centre (servo aim)", gid="image_centre")
        kw = dict(s=9, lw=0, zorder=3)
        self.can = ax.scatter(np.zeros(0), np.zeros(0), c="tab:green", label="can pixels",
                              gid="can_pixels", **kw)
        self.red = ax.scatter(np.zeros(0), np.zeros(0), c="tab:red", label="stripe pixels",
                              gid="edge_pixels", **kw)
        hollow = dict(s=14, facecolors="none", lw=0.8, zorder=3)
        self.can_drop = ax.scatter(np.zeros(0), np.zeros(0), edgecolors="tab:green",
                                   label="dropped (dropout)", gid="can_dropped", **hollow)
        self.red_drop = ax.scatter(np.zeros(0), np.zeros(0), edgecolors="tab:red",
                                   gid="edge_dropped", **hollow)
        (self.edge,) = ax.plot([], [], color="darkred", lw=1.0, ls="--", gid="edge_fit",
                               label="true stripe" if self.ideal else "edge fit (eqs. 16-17)")
        (self.median,) = ax.plot([], [], marker="x", ms=9, mew=1.5, color="blue", ls="none",
                                 gid="can_median", label="blob median (x_o, y_o)")
        (self.error,) = ax.plot([], [], color="blue", lw=0.8, gid="servo_error")
        self.text = ax.text(0.02, 0.98, "", transform=ax.transAxes, fontsize=6, va="top",
                            family="monospace", bbox=dict(fc="white", alpha=0.6, lw=0))
        title = ("camera: ideal sensing (true projection)" if self.ideal
                 else f"camera {w} x {h}: what the robot sees")
        ax.set_title(title, fontsize=9)
        ax.legend(loc="lower left", fontsize=5.5, ncols=2, framealpha=0.7)
        self.dynamic = [self.can, self.red, self.can_drop, self.red_drop, self.edge, self.median,
                        self.error, self.text]

    def update(self, t: int) -> None:
        v, ep = self.views, self.ep
        if self.ideal:
            self.can.set_offsets(v.can_uv[t][v.can_in_view[t]].reshape(-1, 2))
            red = v.edge_uv[t][v.edge_in_view[t]].reshape(-1, 2)
            self.red.set_offsets(red)
            self.edge.set_data(red[:, 0], red[:, 1])
            obs = ep.obs[t]
            self.text.set_text(f"ideal sensing: no pixels, noise or dropout\nP_hat {obs[0]:.1f}, "
                               f"alpha_hat {obs[1]:+.1f}, beta_hat {obs[2]:+.1f} deg\n(the true "
                               "alpha, beta; the head aims at the can)")
            return
        self.can.set_offsets(v.can_px[t][v.can_kept[t]].reshape(-1, 2))
        self.red.set_offsets(v.edge_px[t][v.edge_kept[t]].reshape(-1, 2))
        self.can_drop.set_offsets(v.can_px[t][v.can_dropped[t]].reshape(-1, 2))
        self.red_drop.set_offsets(v.edge_px[t][v.edge_dropped[t]].reshape(-1, 2))
        x_o, y_o = (float(a) for a in v.median[t])
        lost = not math.isfinite(x_o)
        self.median.set_data([] if lost else [x_o], [] if lost else [y_o])
        self.error.set_data([] if lost else [x_o, self.centre[0]],
                            [] if lost else [y_o, self.centre[1]])
        n_red = int(v.n_red[t])
        fitted = n_red >= 2
        w = float(ep.env.camera_width)
        b, a = float(v.b_r[t]), float(v.a_r[t])
        self.edge.set_data([0.0, w] if fitted else [], [a, a + b * w] if fitted else [])
        n_can = int(v.can_kept[t].sum())
        drops = int(v.can_dropped[t].sum() + v.edge_dropped[t].sum())
        slope = (f"b_r {b:+.4f}: beta_hat {v.beta_hat[t]:+.2f} deg" if fitted
                 else f"{n_red} red px: beta_hat kept ({v.beta_hat[t]:+.2f})")
        blob = "can LOST (no green pixel)" if lost else f"x_o, y_o = {x_o:.1f}, {y_o:.1f} px"
        self.text.set_text(f"{n_can} green, {n_red} red px, {drops} dropped\n{blob}\n{slope}\n"
                           f"dPan {v.servo[t, 0]:+.2f}, dTilt {v.servo[t, 1]:+.2f} deg")


class _Traces:
    """Panel 3: alpha_hat, beta_hat, P_hat, v_rot (and Q(s, u)) so far, with the episode's end."""

    def __init__(self, axes: Sequence, episode: Episode):
        self.ep, self.axes = episode, list(axes)
        env, n = episode.env, episode.steps
        steps = np.arange(n + 1)
        self.lines: list[tuple[Any, np.ndarray, np.ndarray]] = []
        ab, p_ax, v_ax = self.axes[:3]
        for col, name, colour, lim in ((1, "alpha_hat", "tab:blue", env.alpha_limit_deg),
                                       (2, "beta_hat", "tab:orange", env.beta_limit_deg)):
            (line,) = ab.plot([], [], color=colour, lw=1.0, label=name, gid=f"trace_{name}")
            self.lines.append((line, steps, episode.obs[:, col]))
            for sign in (-1, 1):  # the failure limits (Table I), where they are in view
                ab.axhline(sign * float(lim), color=colour, lw=0.8, ls=":")
        ab.set_ylim(*_data_limits(episode.obs[:, 1:].ravel(), 10.0))
        (line,) = p_ax.plot([], [], color="tab:brown", lw=1.0, label="P_hat", gid="trace_P_hat")
        self.lines.append((line, steps, episode.obs[:, 0]))
        top = float(env.tilt_range_deg[1] - env.tilt_range_deg[0])
        p_ax.set_ylim(-0.05 * top, 1.08 * top)
        (line,) = v_ax.plot([], [], color="black", lw=0.9, drawstyle="steps-post", label="v_rot",
                            gid="trace_v_rot")
        self.lines.append((line, steps[:n], episode.v_rot))
        v_ax.set_ylim(*_data_limits(np.append(episode.v_rot, 0.0), 2.0))
        if episode.q is not None:
            colours = matplotlib.colormaps["coolwarm"](np.linspace(0, 1, len(episode.actions)))
            for i, a in enumerate(episode.actions):
                (line,) = self.axes[3].plot([], [], color=colours[i], lw=0.9,
                                            label=f"Q(s, {a:+g})", gid=f"trace_q_{i}")
                self.lines.append((line, steps[:n], episode.q[:, i]))
            self.axes[3].set_ylim(*_data_limits(episode.q.ravel(), 0.02))
        labels = ["alpha, beta_hat\n(deg)", "P_hat (deg)", "v_rot (deg/s)", "Q(s, u)"]
        for ax, label in zip(self.axes, labels, strict=False):
            ax.set_xlim(0, max(n, 1))
            ax.set_ylabel(label, fontsize=6.5)
            ax.tick_params(labelsize=6)
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=5.5, ncols=2, framealpha=0.6)
        for ax in self.axes[:-1]:
            ax.tick_params(labelbottom=False)
        self.axes[-1].set_xlabel(f"step (dt = {float(env.dt):g} s)", fontsize=7)
        self.cursors = [ax.axvline(0, color="0.5", lw=0.6) for ax in self.axes]
        colour = ("tab:green" if episode.success else "tab:red" if episode.failure else "0.4")
        self.end = [ax.axvline(n, color=colour, lw=2.0, gid="end_marker") for ax in self.axes]
        self.end_text = self.axes[0].text(0.01, 0.93, "", transform=self.axes[0].transAxes,
                                          fontsize=7, va="top", fontweight="bold", color=colour)
        self.dynamic = [line for line, _, _ in self.lines] + self.cursors + self.end + [
            self.end_text]

    def update(self, t: int) -> None:
        for line, xs, ys in self.lines:
            k = min(t + 1, xs.size)
            line.set_data(xs[:k], ys[:k])
        for cursor in self.cursors:
            cursor.set_xdata([t, t])
        at_end = t == self.ep.steps
        for marker in self.end:
            marker.set_visible(at_end)
        self.end_text.set_text(outcome_text(self.ep) if at_end else "")


def outcome_text(episode: Episode) -> str:
    """"goal ...", "failure ...: <reason>", "time-out ..." or "not ended" at step n."""
    if episode.success:
        return f"goal at step {episode.steps}"
    if episode.failure:
        return f"failure at step {episode.steps}: {FAILURE_NAMES.get(episode.failure, '?')}"
    return f"time-out at step {episode.steps}" if episode.truncated else "not ended"


class _MujocoPanel:
    """Panel 4 (optional): MuJoCo's render of the scene, a chase camera over the head camera."""

    def __init__(self, axes: Sequence, images: dict[int, tuple[np.ndarray, np.ndarray]]):
        self.images = images
        self.dynamic = []
        first = images[min(images)]
        for ax, image, title in zip(axes, first, ("MuJoCo: chase camera", "MuJoCo: head camera"),
                                    strict=True):
            self.dynamic.append(ax.imshow(image, interpolation="nearest"))
            ax.set_title(title, fontsize=8)
            ax.set_axis_off()

    def update(self, t: int) -> None:
        if t not in self.images:  # a frame that was not rendered keeps the last image
            return
        for artist, image in zip(self.dynamic, self.images[t], strict=True):
            artist.set_data(image)


class FrameFigure(NamedTuple):
    """A figure that draws any frame: ``update(t)`` sets its artists to frame t; ``dynamic``
    lists the artists that change between frames (blitted over a static background)."""

    fig: Figure
    update: Callable[[int], None]
    dynamic: list


def build_figure(episode: Episode, views: CameraViews, title: str = "",
                 mujoco_images: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
                 dpi: float = DPI) -> FrameFigure:
    """The frame figure of an episode, to be set to any frame t (0 <= t <= ``episode.steps``).

    Args:
      episode, views: the replay and its camera views (``replay``, ``camera_views``).
      title: the figure's first title line (run, controller, seed, pose).
      mujoco_images: optional frame t -> (chase, head) [H, W, 3] uint8 MuJoCo renders (panel 4).
      dpi: the figure's resolution (pixels per inch; the figure is about 12.6 x 4.1 in).
    """
    n_traces = 4 if episode.q is not None else 3
    cols = [1.15, 1.1, 1.25] + ([0.75] if mujoco_images is not None else [])
    fig = Figure(figsize=(3.6 * sum(cols), 4.1), dpi=dpi)
    grid = fig.add_gridspec(n_traces, len(cols), width_ratios=cols, left=0.05, right=0.985,
                            bottom=0.12, top=0.84, wspace=0.28, hspace=0.12)
    world = _World(fig.add_subplot(grid[:, 0]), episode)
    camera = _Camera(fig.add_subplot(grid[:, 1]), episode, views)
    first = fig.add_subplot(grid[0, 2])
    trace_axes = [first] + [fig.add_subplot(grid[i, 2], sharex=first) for i in range(1, n_traces)]
    panels: list[Any] = [world, camera, _Traces(trace_axes, episode)]
    if mujoco_images is not None:
        column = grid[:, 3].subgridspec(2, 1, hspace=0.15)
        panels.append(_MujocoPanel([fig.add_subplot(column[0]), fig.add_subplot(column[1])],
                                   mujoco_images))
    fig.text(0.5, 0.985, title, ha="center", va="top", fontsize=9)
    step_text = fig.text(0.5, 0.93, "", ha="center", va="top", fontsize=8)
    dt = float(episode.env.dt)

    def update(t: int) -> None:
        if not 0 <= t <= episode.steps:
            raise IndexError(f"frame {t} out of range [0, {episode.steps}]")
        for panel in panels:
            panel.update(t)
        obs = episode.obs[t]
        step_text.set_text(f"step {t}/{episode.steps} ({t * dt:.1f} s): P_hat {obs[0]:.1f}, "
                           f"alpha_hat {obs[1]:+.1f}, beta_hat {obs[2]:+.1f} deg  |  episode: "
                           f"{outcome_text(episode)}")

    dynamic = [a for panel in panels for a in panel.dynamic] + [step_text]
    return FrameFigure(fig, update, dynamic)


def frame_figure(episode: Episode, views: CameraViews, t: int, title: str = "",
                 mujoco_images: dict[int, tuple[np.ndarray, np.ndarray]] | None = None
                 ) -> Figure:
    """The figure of frame ``t``, every artist in place (``build_figure`` set to t)."""
    frame = build_figure(episode, views, title, mujoco_images)
    frame.update(t)
    return frame.fig


def frame_images(frame: FrameFigure, ts: Sequence[int]) -> list[np.ndarray]:
    """[H, W, 3] uint8 RGB images of the frames ``ts``.

    The static part (axes, ticks, legends, table) is drawn once; each frame restores it and
    draws the ``dynamic`` artists over it (blitting), in their z-order within each axes.
    """
    canvas = FigureCanvasAgg(frame.fig)
    for artist in frame.dynamic:
        artist.set_animated(True)
    try:
        canvas.draw()
        background = canvas.copy_from_bbox(frame.fig.bbox)
        order = sorted(frame.dynamic, key=lambda a: (a.axes is not None, a.get_zorder()))
        out = []
        for t in ts:
            frame.update(t)
            canvas.restore_region(background)
            for artist in order:
                frame.fig.draw_artist(artist)
            out.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    finally:
        for artist in frame.dynamic:
            artist.set_animated(False)
    return out


# ---------------------------------------------------------------------------------------------
# MuJoCo's own render (optional).


# Creates a renderer in a child process first: a GL backend that fails can abort the process
# (GLFW without a display does on a second try), which must not take the other panels with it.
_PROBE = ("import sys, mujoco; m = mujoco.MjModel.from_xml_path(sys.argv[1]); "
          "r = mujoco.Renderer(m, 24, 32); r.update_scene(mujoco.MjData(m)); r.render(); "
          "r.close(); print('ok')")


def _scene_path() -> Path:
    """assets/docking.xml, the MJX scene (``docking.mjx_dynamics.XML_PATH``), found without
    importing mujoco: with a ``MUJOCO_GL`` whose library is missing, ``import mujoco`` fails."""
    return Path(vision.__file__).parent / "assets" / "docking.xml"


def mujoco_renderer(height: int = 240, width: int = 320) -> tuple[Any, str]:
    """A (model, ``mujoco.Renderer``) of the MJX scene and "", or (None, why not).

    MuJoCo picks its GL backend from ``MUJOCO_GL`` when it is first imported: egl (a GPU host,
    or Mesa's software EGL), osmesa (libosmesa6), glfw (the default; needs a display). The
    backend is tried in a child process first, so that a failing one cannot abort this one.
    """
    import subprocess
    import sys

    backend = os.environ.get("MUJOCO_GL", "")
    if not backend and not os.environ.get("DISPLAY"):
        return None, "MUJOCO_GL is unset, so glfw, and there is no display"
    where = f"MUJOCO_GL={backend or 'glfw'}"
    try:
        with warnings.catch_warnings():  # fork, then exec at once: JAX's fork warning is moot
            warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
            proc = subprocess.run([sys.executable, "-c", _PROBE, str(_scene_path())],
                                  capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as err:
        return None, f"{where}: the test render did not finish ({type(err).__name__})"
    if proc.returncode != 0 or "ok" not in proc.stdout.split():
        lines = [x.strip() for x in proc.stderr.splitlines()
                 if x.strip() and not x.startswith(" ") and "warp" not in x]
        why = lines[-1] if lines else f"exit status {proc.returncode}"
        return None, f"{where}: {why[:160]}"
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_path(str(_scene_path()))
        return (model, mujoco.Renderer(model, height, width)), ""
    except Exception as err:  # noqa: BLE001 - any GL failure means: no panel
        return None, f"{where}: {type(err).__name__}: {' '.join(str(err).split())[:160]}"


def close_mujoco(handle: Any) -> None:
    """Frees a ``mujoco_renderer`` handle's GL context (None: nothing)."""
    if handle is not None:
        handle[1].close()


def mujoco_images(handle: Any, episode: Episode, ts: Sequence[int]
                  ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Frame t -> (chase camera, head camera) RGB renders [H, W, 3] uint8, for t in ``ts``."""
    import mujoco

    model, renderer = handle
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    out = {}
    for t in ts:
        data.qpos[:5] = episode.pose[t]
        mujoco.mj_forward(model, data)
        x, y, theta = episode.pose[t, :3]
        cam.lookat[:] = (0.5 * x, 0.5 * y, 0.6)
        cam.distance = 1.2 + 0.9 * math.hypot(x, y)
        cam.azimuth = math.degrees(theta) + 35.0
        cam.elevation = -28.0
        renderer.update_scene(data, camera=cam)
        chase = renderer.render().copy()
        renderer.update_scene(data, camera=HEAD_CAMERA)
        out[t] = (chase, renderer.render().copy())
    return out


# ---------------------------------------------------------------------------------------------
# Output.


def write_gif(images: Sequence[np.ndarray], path: Path, fps: float) -> None:
    """A palette GIF (one shared 255-colour palette, no dithering), looping, at ``fps``."""
    from PIL import Image

    frames = [Image.fromarray(im) for im in images]
    picks = sorted({0, len(frames) // 2, len(frames) - 1})
    sample = Image.fromarray(np.concatenate([images[i] for i in picks], axis=0))
    palette = sample.quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    indexed = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    step_ms = max(20, round(1000.0 / fps))
    durations = [step_ms] * (len(indexed) - 1) + [max(step_ms, END_HOLD_MS)]

    def save(tmp: str) -> None:
        indexed[0].save(tmp, format="GIF", save_all=True, append_images=indexed[1:], loop=0,
                        duration=durations, optimize=False)

    with atomic_file(path) as tmp:
        save(tmp)


def write_strip(images: Sequence[np.ndarray], path: Path) -> None:
    """The frames one below the other in one PNG (palette-compressed)."""
    from PIL import Image

    gap = np.full((6, images[0].shape[1], 3), 255, np.uint8)
    parts = [p for im in images for p in (im, gap)][:-1]
    strip = Image.fromarray(np.concatenate(parts, axis=0))
    strip = strip.quantize(colors=255, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    with atomic_file(path) as tmp:
        strip.save(tmp, format="PNG", optimize=True)


def write_mp4(images: Sequence[np.ndarray], path: Path, fps: float) -> None:
    """An H.264 MP4 through imageio's ffmpeg plugin (``mp4_available``); frames are padded
    with white to even sizes (yuv420p needs them)."""
    import imageio.v2 as imageio

    h, w = images[0].shape[:2]
    pad = ((0, h % 2), (0, w % 2), (0, 0))

    def save(tmp: str) -> None:
        # imageio starts ffmpeg with subprocess (fork, then exec at once): JAX's warning about
        # forking a multithreaded process does not apply.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
            with imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264",
                                    pixelformat="yuv420p", macro_block_size=1) as writer:
                for im in images:
                    writer.append_data(np.pad(im, pad, constant_values=255))

    with atomic_file(path) as tmp:
        save(tmp)


class Written(NamedTuple):
    """What ``write`` wrote: the path, the frames drawn and the file's size in bytes."""

    path: Path
    frames: tuple[int, ...]
    size: int


def write(episode: Episode, path: str | os.PathLike, every: int | None = None, fps: float = 10.0,
          title: str = "", mujoco: Any = None, strip_frames: int = STRIP_FRAMES) -> Written:
    """Draws the episode and writes it to ``path`` atomically: .gif, .png (a strip of
    ``strip_frames`` frames, first and last included) or .mp4.

    Args:
      episode: the replay.
      path: the output file; its suffix picks the format.
      every: steps between animation frames (default: at most ``MAX_FRAMES`` frames).
      fps: animation frames per second.
      title: the figure's title line.
      mujoco: a ``mujoco_renderer`` handle for panel 4, or None.
    """
    path = Path(path)
    views = camera_views(episode)
    suffix = path.suffix.lower()
    if suffix == ".png":
        ts = sorted({int(round(x)) for x in np.linspace(0, episode.steps, strip_frames)})
    else:
        ts = frame_indices(episode.steps, every or default_every(episode.steps))
    images = mujoco_images(mujoco, episode, ts) if mujoco is not None else None
    with matplotlib.rc_context({"font.size": 7}):
        frame = build_figure(episode, views, title, images,
                             dpi=STRIP_DPI if suffix == ".png" else DPI)
        rgb = frame_images(frame, ts)
    if suffix == ".png":
        write_strip(rgb, path)
    elif suffix == ".mp4":
        write_mp4(rgb, path, fps)
    else:
        write_gif(rgb, path, fps)
    return Written(path, tuple(ts), path.stat().st_size)


def describe(source: Source, choice: Choice, episode: Episode) -> str:
    """The figure's title line: run, controller, seed, pose, condition, sensing, base."""
    env = episode.env
    name = plots.CONTROLLER_NAME.get(choice.controller, choice.controller)
    conds = cfg_mod.conditions(source.config)
    labels = ", ".join(f"{k}={v}" for k, v in conds[choice.condition][0].items())
    cond = f", condition {choice.condition} ({labels})" if len(conds) > 1 else ""
    return (f"{source.name}: {name}, seed {choice.seed}, pose {choice.pose}{cond} "
            f"({env.sensing} sensing, {env.dynamics} base)")
