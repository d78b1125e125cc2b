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


def plot_trajectories(track, panels: list[tuple[str, list]], out: str | None = None):
    """One panel per (title, episodes); each episode's path coloured by speed on a shared scale."""
    vmax = max([float(e.speed.max()) for _, eps in panels for e in eps] + [1e-3])
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 5.0), squeeze=False)
    lines = None
    for ax, (title, episodes) in zip(axes[0], panels):
        draw_track(ax, track)
        for episode in episodes:
            lines = speed_lines(ax, episode.xy, episode.speed, vmax)
            if episode.crashed:
                ax.plot(*episode.xy[-1], "rx", ms=8)
        ax.set_title(title)
    if lines is not None:
        fig.colorbar(lines, ax=axes[0].tolist(), label="speed (m/s)", shrink=0.8)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110, bbox_inches="tight")
        plt.close(fig)
    return fig
