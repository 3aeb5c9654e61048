"""Figures: each skill's behaviour drawn on the workspace (PNG, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt


def _push_shape(env_id: str | None) -> str | None:
    if not env_id or not env_id.startswith("didi/Push"):
        return None
    import gymnasium as gym

    import didi_cli.envs  # noqa: F401

    return str(gym.spec(env_id).kwargs.get("shape", "T"))


def skills_figure(
    path: Path,
    segments: npt.NDArray[np.floating],
    *,
    env_id: str | None,
    rollouts: list[Any] | None = None,
    labels: list[str] | None = None,
    title: str = "",
) -> Path:
    """One panel per skill. Push: agent path (thin) and block path (thick) on the 512x512 workspace,
    the start pose in green and the end pose in grey; otherwise the first two state dimensions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    k = segments.shape[0]
    cols = min(k, 4)
    rows = int(np.ceil(k / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    shape = _push_shape(env_id)
    for i in range(rows * cols):
        ax = axes[i // cols][i % cols]
        if i >= k:
            ax.axis("off")
            continue
        colour = plt.get_cmap("tab10")(i % 10)
        if rollouts:
            r = rollouts[i]
            paths = [r.observations[j, : r.lengths[j] + 1] for j in range(len(r.lengths))]
        else:
            paths = list(segments[i])
        for p in paths:
            if shape is not None:
                ax.plot(p[:, 0], p[:, 1], color=colour, lw=0.5, alpha=0.5)
                ax.plot(p[:, 2], p[:, 3], color=colour, lw=1.6, alpha=0.8)
            else:
                ax.plot(p[:, 0], p[:, 1], color=colour, lw=1.0, alpha=0.7)
        if shape is not None:
            from didi_cli.envs.shapes import outline_world

            for p, face in ((paths[0][0], "#7bc47f"), (paths[0][-1], "#9a9a9a")):
                ax.add_patch(
                    Polygon(
                        outline_world(shape, p[2:5]),
                        closed=True,
                        fc=face,
                        ec="k",
                        lw=0.5,
                        alpha=0.5,
                    )
                )
            ax.set_xlim(0, 512)
            ax.set_ylim(512, 0)  # image coordinates, as rendered
            ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(labels[i] if labels else f"skill {i}", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
