"""Figures: trajectories over the track, coloured by speed (paper 001 Fig. 7.2 style)."""
from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection


def draw_track(ax, track, color="0.25") -> None:
    for ring in (track.left, track.right):
        closed = np.vstack([ring, ring[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color=color, lw=1.0)
    ax.plot(*track.xy[0], marker="|", color="k", ms=12)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def speed_lines(ax, xy: np.ndarray, speed: np.ndarray, vmax: float):
    points = xy.reshape(-1, 1, 2)
    segments = np.concatenate([points[:-1], points[1:]], axis=1)
    lines = LineCollection(segments, cmap="viridis", norm=plt.Normalize(0.0, vmax), linewidths=2.0)
    lines.set_array(0.5 * (speed[:-1] + speed[1:]))
    ax.add_collection(lines)
    return lines


def plot_trajectories(track, panels: list[tuple], out: str | None = None, columns: int | None = None):
    """One panel per (title, episodes) on `track`, or per (title, episodes, its own track); every
    episode's path is coloured by speed on one shared scale."""
    vmax = max([float(e.speed.max()) for panel in panels for e in panel[1]] + [1e-3])
    columns = columns or len(panels)
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5.5 * columns, 5.0 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    lines = None
    for ax, (title, episodes, *own) in zip(axes.flat, panels):
        draw_track(ax, own[0] if own else track)
        for episode in episodes:
            lines = speed_lines(ax, episode.xy, episode.speed, vmax)
            if episode.crashed:
                ax.plot(*episode.xy[-1], "rx", ms=8)
        ax.set_title(title)
    if lines is not None:
        fig.colorbar(lines, ax=axes.ravel().tolist(), label="speed (m/s)", shrink=0.8)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110, bbox_inches="tight")
        plt.close(fig)
    return fig
