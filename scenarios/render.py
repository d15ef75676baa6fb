"""Pictures of closed-loop episodes: top-view animation (GIF or MP4) and a summary plot.

Everything is drawn with matplotlib's Agg backend from an :class:`~scenarios.closed_loop.Episode`
log (no display needed; matplotlib is imported inside the functions). The top view shows the
road, sidewalks and zebra crossings, the walk graph, pedestrians (true and observed), their
99 % prediction ellipses per branch, the ego body and its MPC plan.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from prediction.plotting import strips
from scenarios.episode import Episode
from scenarios.geometry import LANE_WIDTH, body_corners, road_layout, walk_graph

ASPHALT = "#6b6b6b"
GRASS = "#b9d3a5"
SIDEWALK = "#d0d0d0"
ZEBRA = "#f4f4f4"
PED_COLOURS = (
    "tab:red",
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:green",
)
"""Colour of pedestrian ``i`` (and its predictions): ``PED_COLOURS[i % 8]``."""


def _save_figure(fig: Any, path: str | Path) -> Path:
    """Save ``fig`` at ``path``, creating the folder."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p)
    return p


def _agg_figure(figsize: tuple[float, float], dpi: int) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(111)


def draw_background(ax: Any, *, extent: float = 45.0, show_graph: bool = True) -> Any:
    """Road, sidewalks, zebra crossings and (optionally) the walk graph's centre lines.

    Parameters
    ----------
    ax : matplotlib Axes
    extent : float
        Half size of the drawn area [m].
    show_graph : bool
        Draw the walk graph's edges (thin purple lines) and nodes.
    """
    from matplotlib.patches import Polygon, Rectangle

    lay = road_layout()
    k = lay.kerb
    ax.set_facecolor(GRASS)
    ax.add_patch(Rectangle((-k, -extent), 2 * k, 2 * extent, fc=ASPHALT, ec="none", zorder=0))
    ax.add_patch(Rectangle((-extent, -k), 2 * extent, 2 * k, fc=ASPHALT, ec="none", zorder=0))
    box = lay.box_half
    style = {"color": "white", "lw": 0.8, "zorder": 1}
    for sgn in (-1, 1):  # lane edges and centre lines outside the turning box
        for a, b in ((-extent, -box), (box, extent)):
            ax.plot([a, b], [sgn * LANE_WIDTH, sgn * LANE_WIDTH], **style)
            ax.plot([sgn * LANE_WIDTH, sgn * LANE_WIDTH], [a, b], **style)
    for a, b in ((-extent, -box), (box, extent)):
        ax.plot([a, b], [0, 0], color="white", lw=0.8, ls=(0, (4, 4)), zorder=1)
        ax.plot([0, 0], [a, b], color="white", lw=0.8, ls=(0, (4, 4)), zorder=1)
    graph = walk_graph()
    for e, poly in strips(graph):
        g = graph.geometry(e.id)
        u = g.direction
        n = np.array([-u[1], u[0]]) * e.width / 2
        if e.kind == "crosswalk":  # painted between the kerbs only (no extension into corners)
            inner = poly + np.array([u, -u, -u, u]) * e.width / 2
            ax.add_patch(Polygon(inner, fc=ASPHALT, ec="none", zorder=1))
            for s in np.arange(0.25, g.length - 0.25, 1.0):  # zebra bars across the walk line
                c0 = g.p0 + u * s
                bar = [c0 + n * 0.85, c0 + n * 0.85 + u * 0.5, c0 - n * 0.85 + u * 0.5, c0 - n * 0.85]
                ax.add_patch(Polygon(bar, fc=ZEBRA, ec="none", zorder=1.5))
        else:
            ax.add_patch(Polygon(poly, fc=SIDEWALK, ec="none", zorder=1))
        if show_graph:
            ax.plot([g.p0[0], g.p1[0]], [g.p0[1], g.p1[1]], color="#8e44ad", lw=0.5, alpha=0.7, zorder=2)
    if show_graph:
        xy = np.array([n.xy for n in graph.nodes.values()])
        ax.plot(xy[:, 0], xy[:, 1], "o", ms=2, mfc="white", mec="#8e44ad", mew=0.5, zorder=2)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return ax


def draw_step(ax: Any, episode: Episode, k: int, *, ellipse_every: int = 5) -> list[Any]:
    """Draw the dynamic content of policy step ``k``; returns the artists (to remove later).

    The predictions made at step ``k`` (every ``ellipse_every``-th ellipse), the pedestrians
    (true bodies, observed positions), the other cars, the ego body and its plan, and a caption.
    """
    kk = min(k, len(episode.controls) - 1) if len(episode.controls) else 0  # the step's plan
    return [
        *_draw_predictions(ax, episode, kk, ellipse_every),
        *_draw_pedestrians(ax, episode, k, kk),
        *_draw_cars(ax, episode, k),
        *_draw_ego(ax, episode, k, kk),
        _caption(ax, episode, k, kk),
    ]


def _draw_predictions(ax: Any, ep: Episode, kk: int, every: int) -> list[Any]:
    """Mean paths and 99 % ellipses of step ``kk``'s predictions (stronger: likelier branch)."""
    from matplotlib.patches import Ellipse

    arts: list[Any] = []
    for j in np.flatnonzero(ep.pred_step == kk):
        col = PED_COLOURS[int(ep.pred_ped[j]) % len(PED_COLOURS)]
        cen, axes, ang = ep.pred_centers[j], ep.pred_axes[j], ep.pred_angles[j]
        arts += ax.plot(cen[:, 0], cen[:, 1], color=col, lw=0.8, alpha=0.8, zorder=4)
        alpha = 0.25 + 0.5 * float(ep.pred_weight[j])
        for h in range(every, len(cen), every):
            e = Ellipse(
                cen[h],
                2 * axes[h, 0],
                2 * axes[h, 1],
                angle=float(np.degrees(ang[h])),
                fill=False,
                ec=col,
                lw=0.6,
                alpha=alpha,
                zorder=4,
            )
            ax.add_patch(e)
            arts.append(e)
    return arts


def _draw_pedestrians(ax: Any, ep: Episode, k: int, kk: int) -> list[Any]:
    """The active pedestrians' bodies and numbers at step ``k``, their observations at ``kk``."""
    from matplotlib.patches import Circle

    arts: list[Any] = []
    for i in np.flatnonzero(ep.ped_active[k]):
        p = ep.ped_states[k, i]
        col = PED_COLOURS[i % len(PED_COLOURS)]
        c = Circle(p[:2], ep.ped_radius[i], fc=col, ec="k", lw=0.5, zorder=6)
        ax.add_patch(c)
        arts.append(c)
        arts += ax.plot(p[0], p[1], "o", ms=6, mfc=col, mec="k", mew=0.6, zorder=6)
        arts.append(ax.text(p[0] + 0.6, p[1] + 0.6, str(i), fontsize=6, zorder=7))
        obs = ep.ped_observed[kk, i]
        if np.all(np.isfinite(obs)):
            arts += ax.plot(obs[0], obs[1], "x", color="k", ms=3, mew=0.6, zorder=7)
    return arts


def _draw_cars(ax: Any, ep: Episode, k: int) -> list[Any]:
    """The other cars' bodies at step ``k`` (highway-env cars have the ego's size)."""
    from matplotlib.patches import Polygon

    arts = []
    for row in ep.vehicles[k]:
        if row[0] > 0:
            poly = Polygon(body_corners(row[1:]), fc="#3b7dd8", ec="k", lw=0.5, zorder=6)
            ax.add_patch(poly)
            arts.append(poly)
    return arts


def _draw_ego(ax: Any, ep: Episode, k: int, kk: int) -> list[Any]:
    """The ego body at step ``k`` and the plan of step ``kk`` (red: the braking fallback)."""
    from matplotlib.patches import Polygon

    arts: list[Any] = []
    if len(ep.controls):
        plan = ep.plans[kk]
        colour = "tab:red" if ep.fallback[kk] else "tab:green"
        arts += ax.plot(plan[:, 0], plan[:, 1], "-", color=colour, lw=1.5, zorder=9)
        arts += ax.plot(plan[::5, 0], plan[::5, 1], "o", color=colour, ms=2, zorder=9)
    body = Polygon(body_corners(ep.ego[k]), fc="#f1c40f", ec="k", lw=0.8, zorder=8)
    ax.add_patch(body)
    arts.append(body)
    return arts


def _caption(ax: Any, ep: Episode, k: int, kk: int) -> Any:
    """Time, speed, smallest clearance and the fallback flag of step ``k``."""
    finite = ep.clearance[k][np.isfinite(ep.clearance[k])]
    txt = (
        f"t = {ep.t[k]:4.1f} s   v = {ep.ego[k, 3]:4.1f} m/s"
        + (f"   clearance {finite.min():4.1f} m" if finite.size else "")
        + ("   FALLBACK" if len(ep.controls) and ep.fallback[kk] else "")
    )
    return ax.text(
        0.02,
        0.98,
        txt,
        transform=ax.transAxes,
        va="top",
        fontsize=8,
        family="monospace",
        bbox={"fc": "white", "alpha": 0.8, "lw": 0},
        zorder=10,
    )


def _frames(
    episode: Episode, every: int, extent: float, follow: bool, dpi: int, size: float
) -> Iterator[np.ndarray]:
    """RGB frames ``(H, W, 3)`` uint8 of the top view, every ``every``-th policy step."""
    fig, ax = _agg_figure((size, size), dpi)
    draw_background(ax, extent=60.0)
    ax.set_title(f"{episode.scenario} - predictor {episode.predictor} - seed {episode.seed}", fontsize=9)
    ax.plot(episode.route_points[:, 0], episode.route_points[:, 1], color="white", lw=0.6, ls=":", zorder=3)
    fig.tight_layout()
    steps = list(range(0, len(episode.t), every))
    if steps[-1] != len(episode.t) - 1:
        steps.append(len(episode.t) - 1)
    for k in steps:
        if follow:
            centre = 0.5 * episode.ego[k, :2]
            ax.set_xlim(centre[0] - extent, centre[0] + extent)
            ax.set_ylim(centre[1] - extent, centre[1] + extent)
        arts = draw_step(ax, episode, k)
        fig.canvas.draw()
        yield np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        for a in arts:
            a.remove()


def check_animation_path(path: str | Path) -> None:
    """Fail early (before an episode is run) if ``path`` cannot be written as an animation.

    Raises
    ------
    ValueError
        The suffix is neither ``.gif`` nor ``.mp4``.
    ScenarioError
        ``.mp4`` and the optional ``imageio-ffmpeg`` is not installed.
    """
    from scenarios.errors import ScenarioError

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animation path must end in .gif or .mp4, got '{p}'")
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # type: ignore[import-untyped]  # noqa: F401  (no stubs)
        except ImportError:
            raise ScenarioError(
                "writing MP4 needs imageio-ffmpeg: pip install 'pedmpc[video]' (or write a .gif)"
            ) from None


def write_animation(
    episode: Episode,
    path: str | Path,
    *,
    every: int = 2,
    extent: float = 30.0,
    follow: bool = True,
    dpi: int = 80,
    size: float = 6.0,
) -> Path:
    """Animate an episode (top view, every ``every``-th policy step) as a GIF or an MP4.

    Parameters
    ----------
    episode : Episode
        Logged with ``log_predictions=True`` to show the ellipses.
    path : str or Path
        ``.gif`` (Pillow) or ``.mp4`` (H.264 through the optional ``imageio-ffmpeg``, which
        ships its own ffmpeg: ``pip install 'pedmpc[video]'``).
    every : int
        Frame stride in policy steps (10 Hz): 2 gives 5 frames per second of simulated time,
        played in real time.
    extent : float
        Half width of the view [m].
    follow : bool
        Centre the view between the ego and the intersection centre.
    dpi, size : int, float
        Resolution [dots per inch] and size [inch] of the square frames.

    Raises
    ------
    ValueError
        Another file suffix, or a stride below 1.
    ScenarioError
        ``.mp4`` without ``imageio-ffmpeg`` (the message says how to install it).
    """
    p = Path(path)
    check_animation_path(p)
    suffix = p.suffix.lower()
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    p.parent.mkdir(parents=True, exist_ok=True)
    frames = _frames(episode, every, extent, follow, dpi, size)
    fps = 1.0 / (episode.dt * every)
    if suffix == ".gif":
        from PIL import Image

        pal = [Image.fromarray(f).convert("P", palette=Image.Palette.ADAPTIVE, colors=128) for f in frames]
        pal[0].save(
            p, save_all=True, append_images=pal[1:], duration=int(round(1000 / fps)), loop=0, optimize=False
        )
        return p
    import imageio_ffmpeg

    first = next(frames)
    h, w = first.shape[:2]
    writer = imageio_ffmpeg.write_frames(
        str(p),
        (w, h),
        fps=fps,
        codec="libx264",
        pix_fmt_out="yuv420p",
        macro_block_size=2,
        output_params=["-loglevel", "error"],
    )
    writer.send(None)  # start the ffmpeg process
    try:
        writer.send(np.ascontiguousarray(first))
        for f in frames:
            writer.send(np.ascontiguousarray(f))
    finally:
        writer.close()
    return p


def write_gif(
    episode: Episode,
    path: str | Path,
    *,
    every: int = 2,
    extent: float = 30.0,
    follow: bool = True,
    dpi: int = 80,
    size: float = 6.0,
) -> Path:
    """Animate an episode as a GIF: :func:`write_animation` with a ``.gif`` path."""
    p = Path(path)
    if p.suffix.lower() != ".gif":
        raise ValueError(f"write_gif writes a .gif, got '{p}' (use write_animation for .mp4)")
    return write_animation(episode, p, every=every, extent=extent, follow=follow, dpi=dpi, size=size)


def write_frame(episode: Episode, k: int, path: str | Path, *, extent: float = 30.0, dpi: int = 100) -> Path:
    """One top-view frame of step ``k`` as a PNG."""
    fig, ax = _agg_figure((6, 6), dpi)
    draw_background(ax, extent=60.0)
    centre = 0.5 * episode.ego[k, :2]
    ax.set_xlim(centre[0] - extent, centre[0] + extent)
    ax.set_ylim(centre[1] - extent, centre[1] + extent)
    draw_step(ax, episode, k)
    fig.tight_layout()
    return _save_figure(fig, path)


def summary_plot(episode: Episode, path: str | Path | None = None, *, dpi: int = 100) -> Any:
    """Speed, pedestrian clearance and solve time over the episode; saved if ``path`` is given.

    Returns the matplotlib Figure.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ep = episode
    m = ep.metrics
    fig = Figure(figsize=(7, 7), dpi=dpi)
    FigureCanvasAgg(fig)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    ax1.plot(ep.t, ep.ego[:, 3], color="tab:blue", label="speed")
    if len(ep.controls):
        ax1b = ax1.twinx()
        ax1b.step(ep.t[:-1], ep.controls[:, 0], where="post", color="tab:gray", lw=0.8, label="acceleration")
        ax1b.set_ylabel("a [m/s$^2$]", color="tab:gray")
    ax1.set_ylabel("v [m/s]")
    if m.goal_reached:
        ax1.axvline(m.time_to_goal, color="tab:green", ls="--", lw=0.8)
        ax1.text(m.time_to_goal, 0.5, " goal", color="tab:green", fontsize=8)
    ax1.set_ylim(bottom=0)
    title = (
        f"{ep.scenario} / {ep.predictor} / seed {ep.seed}: "
        f"{'COLLISION' if m.collision else 'no collision'}, min clearance "
        f"{m.min_clearance:.2f} m, goal {m.time_to_goal:.1f} s"
    )
    ax1.set_title(title, fontsize=9)
    for i in range(ep.clearance.shape[1]):
        c = np.where(ep.ped_active[:, i], ep.clearance[:, i], np.nan)
        c = np.where(c < 30, c, np.nan)
        ax2.plot(ep.t, c, lw=1, label=f"ped {i} ({ep.ped_behaviours[i]})")
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_ylabel("clearance [m]")
    if ep.clearance.shape[1]:
        ax2.legend(fontsize=7, loc="upper right")
    ax3.plot(ep.t[:-1], 1e3 * ep.solve_time, color="tab:purple", lw=0.8)
    fb = np.flatnonzero(ep.fallback)
    if fb.size:
        ax3.plot(ep.t[fb], 1e3 * ep.solve_time[fb], "rx", ms=4, label="fallback")
        ax3.legend(fontsize=7)
    ax3.set_ylabel("solve time [ms]")
    ax3.set_xlabel("t [s]")
    for ax in (ax1, ax2, ax3):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    if path is not None:
        _save_figure(fig, path)
    return fig


def st_diagram(
    scenario: Any,
    seed: int,
    episodes: Sequence[Episode],
    path: str | Path | None = None,
    *,
    margin: float = 0.5,
    dpi: int = 100,
) -> Any:
    """Arc length over time of episodes of one scenario seed, against the zebras' blocked times.

    Each crossing of the ego's path is a band of arc length (body on the zebra); the times
    during which a pedestrian is in conflict with it are shaded (light: the yield rule, dark:
    occupancy only, see :mod:`scenarios.yield_reference`). The dashed line is the yield
    reference (speed limit, no acceleration limit); each episode's ``s(t)`` is drawn on top.

    Parameters
    ----------
    scenario : Scenario
    seed : int
    episodes : sequence of Episode
        Runs of ``scenario`` with ``seed`` (e.g. one per predictor).
    path : str, Path or None
        Save the figure there (PNG) if given.
    margin : float
        Clearance margin of the references [m].

    Returns
    -------
    matplotlib.figure.Figure
    """
    from scenarios.closed_loop import ego_route, episode_tracks
    from scenarios.yield_reference import yield_reference

    for ep in episodes:
        if ep.scenario != scenario.name or ep.seed != seed:
            raise ValueError(
                f"episode {ep.scenario!r} seed {ep.seed} is not of scenario {scenario.name!r} seed {seed}"
            )
    tracks = episode_tracks(scenario, seed)
    goal_s = ego_route(scenario)[1]
    ref = yield_reference(scenario, seed, margin=margin, tracks=tracks)
    occ = yield_reference(scenario, seed, margin=margin, tracks=tracks, still_speed=math.inf)
    fig, ax = _agg_figure((7, 4.5), dpi)
    t_end = (
        max(
            [ref.time_to_goal if ref.feasible else 0.0]
            + [float(ep.t[-1]) for ep in episodes]
            + [scenario.duration * 0.5]
        )
        + 1.0
    )
    _draw_blocked_zebras(ax, ref, tracks, margin, t_end)
    _draw_yield_reference(ax, ref, goal_s)
    for ep in episodes:
        m = ep.metrics
        ax.plot(
            ep.t,
            ep.s,
            lw=1.6,
            label=f"{ep.predictor}: goal {m.time_to_goal:.1f} s, min clr {m.min_clearance:.2f} m",
        )
    ax.axhline(goal_s, color="tab:green", lw=0.8)
    ax.set_xlim(0, t_end)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("ego arc length s [m]")
    ax.set_title(
        f"{scenario.name}, seed {seed}: light = yield rule, dark = occupancy "
        f"(occupancy reference {occ.ratio:.2f}x)",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    if path is not None:
        _save_figure(fig, path)
    return fig


def _draw_blocked_zebras(ax: Any, ref: Any, tracks: Any, margin: float, t_end: float) -> None:
    """Each zebra's arc-length band, shaded over the times it is blocked (light: the yield
    rule, dark: occupancy only) up to ``t_end`` [s]."""
    from scenarios.yield_reference import blocked_intervals

    for cw in ref.crossings:
        c = cw.crossing
        ax.axhspan(c.s_enter, c.s_exit, color="0.9", zorder=0)
        ax.text(0.2, 0.5 * (c.s_enter + c.s_exit), f"zebra {c.name}", va="center", fontsize=7)
        for still, colour in ((None, "#f4b6b6"), (math.inf, "#c0392b")):
            kw = {} if still is None else {"still_speed": still}
            for a, b in blocked_intervals(tracks, c, margin=margin, **kw):
                ax.fill_between(
                    [max(a, 0.0), min(b, t_end)], c.s_enter, c.s_exit, color=colour, lw=0, zorder=1
                )


def _draw_yield_reference(ax: Any, ref: Any, goal_s: float) -> None:
    """The yield reference's ``s(t)``: drive, wait before each zebra, cross, drive to the goal
    (nothing when it is infeasible)."""
    from scenarios.closed_loop import PATH_MARGIN_BEHIND

    if not ref.feasible:
        return
    pts = [(0.0, PATH_MARGIN_BEHIND)]
    for cw in ref.crossings:
        pts += [(cw.arrival, cw.crossing.s_enter), (cw.enter, cw.crossing.s_enter)]
    pts.append((ref.time_to_goal, goal_s))
    ax.plot(
        *zip(*pts, strict=True), ls="--", color="k", lw=1.2, label=f"yield reference ({ref.ratio:.2f}x free)"
    )
