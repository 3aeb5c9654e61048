"""Figures: each skill's behaviour drawn on the workspace (PNG, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt


def skills_figure(
    path: Path,
    segments: npt.NDArray[np.floating],
    *,
    env_id: str | None,
    rollouts: list[Any] | None = None,
    labels: list[str] | None = None,
    title: str = "",
) -> Path:
    """One column per skill. Top row: the generated segments (one forward pass from each
    start state); bottom row, when given: closed-loop rollouts. Push: agent path (thin)
    and block path (thick) on the 512x512 workspace, the first start pose in green and
    where it ended in grey; other domains: the first two state dimensions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = segments.shape[0]
    rows = 2 if rollouts else 1
    fig, axes = plt.subplots(
        rows, k, figsize=(3.0 * k, 3.3 * rows), squeeze=False, layout="constrained"
    )
    from didi_cli.envs import push_shape

    shape = push_shape(env_id)
    for i in range(k):
        colour = plt.get_cmap("tab10")(i % 10)
        panels = [("plans", list(segments[i]))]
        if rollouts:
            r = rollouts[i]
            panels.append(
                ("rollouts", [r.observations[j, : r.lengths[j] + 1] for j in range(len(r.lengths))])
            )
        for row, (kind, paths) in enumerate(panels):
            ax = axes[row][i]
            _draw_paths(ax, paths, colour, shape)
            name = labels[i] if labels else f"skill {i}"
            ax.set_title(f"{name} ({kind})", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _draw_paths(
    ax: Any, paths: list[npt.NDArray[np.floating]], colour: Any, shape: str | None
) -> None:
    from matplotlib.patches import Polygon

    for p in paths:
        if shape is not None:
            ax.plot(p[:, 0], p[:, 1], color=colour, lw=0.5, alpha=0.5)
            ax.plot(p[:, 2], p[:, 3], color=colour, lw=1.6, alpha=0.8)
        else:
            ax.plot(p[:, 0], p[:, 1], color=colour, lw=1.0, alpha=0.7)
    if shape is not None:
        from didi_cli.envs.shapes import outline_world

        for pose, face in ((paths[0][0], "#7bc47f"), (paths[0][-1], "#9a9a9a")):
            ax.add_patch(
                Polygon(
                    outline_world(shape, pose[2:5]), closed=True, fc=face, ec="k", lw=0.5, alpha=0.5
                )
            )
        ax.set_xlim(0, 512)
        ax.set_ylim(512, 0)  # image coordinates, as rendered
        ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
