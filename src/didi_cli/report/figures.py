"""Figures: each skill's behaviour drawn on the workspace (PNG, headless)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

START_FACE, END_FACE, GOAL_EDGE = "#7bc47f", "#9a9a9a", "#2f7d32"


def skills_figure(
    path: Path,
    segments: npt.NDArray[np.floating],
    *,
    env_id: str | None,
    rollouts: list[Any] | None = None,
    labels: list[str] | None = None,
    title: str = "",
) -> Path:
    """One column per skill. With two or more skills the top row holds one start state per
    panel with every skill's segment from it in that skill's colour: where the starts are
    spread over the workspace (human demonstrations), the panels of all starts overlaid
    look alike even when the skills part at each start. Then, per skill, the generated
    segments (one forward pass from each start state) and, when given, closed-loop
    rollouts. Push: agent path (thin; bold in the top row, with its start as a dot) and
    block path (thick) on the 512x512 workspace, the first start pose in green and where
    it ended in grey; other domains: the first two state dimensions."""
    from didi_cli.envs import locomotion_name
    from didi_cli.envs.kitchen import is_kitchen, kitchen_available

    if rollouts and env_id is not None and locomotion_name(env_id) is not None:
        return locomotion_figure(path, env_id, rollouts, labels=labels, title=title)
    if rollouts and is_kitchen(env_id) and kitchen_available():
        assert env_id is not None
        return kitchen_figure(path, env_id, rollouts, labels=labels, title=title)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = segments.shape[0]
    shared = k > 1
    rows = 1 + int(shared) + int(bool(rollouts))
    fig, axes = plt.subplots(
        rows, k, figsize=(3.0 * k, 3.3 * rows), squeeze=False, layout="constrained"
    )
    from didi_cli.envs import push_shape

    shape = push_shape(env_id)
    if shared:
        for j, ax in enumerate(axes[0]):
            if j >= segments.shape[1]:
                ax.axis("off")
                continue
            for i in range(k):
                colour = plt.get_cmap("tab10")(i % 10)
                # the start pose once; the skills' paths say where each one goes
                poses = ("start",) if i == 0 else ()
                _draw_paths(ax, [segments[i, j]], colour, shape, poses=poses, goal=i == 0)
                if shape is not None:  # what the skill does from here: the agent's path
                    ax.plot(segments[i, j, :, 0], segments[i, j, :, 1], color=colour, lw=1.6)
            if shape is not None:  # the agent's start, zoomed on the plans
                ax.plot(*segments[0, j, 0, :2], "o", color="k", ms=4, zorder=4)
                pts = segments[:, j].reshape(-1, segments.shape[-1])
                xy = np.concatenate([pts[:, 0:2], pts[:, 2:4]])
                centre = (xy.min(0) + xy.max(0)) / 2
                half = max(np.ptp(xy, axis=0).max() / 2 + 40, 80)
                ax.set_xlim(centre[0] - half, centre[0] + half)
                ax.set_ylim(centre[1] + half, centre[1] - half)
            ax.set_title(f"start {j}: every skill's plan", fontsize=8)
    for i in range(k):
        colour = plt.get_cmap("tab10")(i % 10)
        panels = [("plans", list(segments[i]))]
        if rollouts:
            r = rollouts[i]
            panels.append(
                ("rollouts", [r.observations[j, : r.lengths[j] + 1] for j in range(len(r.lengths))])
            )
        for row, (kind, paths) in enumerate(panels, start=int(shared)):
            ax = axes[row][i]
            _draw_paths(ax, paths, colour, shape, goal=True)
            name = labels[i] if labels else f"skill {i}"
            what = "plans from every start" if kind == "plans" else "closed-loop episodes"
            ax.set_title(f"{name}\n{what}", fontsize=7)
    _key(fig, k, labels, shape, goal=True)
    return _save(fig, path, title, dpi=90)


def locomotion_figure(
    path: Path,
    env_id: str,
    rollouts: list[Any],
    *,
    labels: list[str] | None = None,
    title: str = "",
) -> Path:
    """The skills' closed-loop state trajectories over time, a colour per skill and a thin
    line per episode: distance travelled (torso x), torso height and torso angle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from didi_cli.envs.locomotion import torso_path

    rows = (("distance x (m)", None), ("torso height z (m)", 0), ("torso angle (rad)", 1))
    fig, axes = plt.subplots(len(rows), 1, figsize=(7.0, 6.5), sharex=True, layout="constrained")
    for i, r in enumerate(rollouts):
        colour = plt.get_cmap("tab10")(i % 10)
        x = torso_path(env_id, r.observations, r.lengths)[..., 0]
        for j, length in enumerate(r.lengths.tolist()):
            t = np.arange(length + 1)
            for ax, (_, dim) in zip(axes, rows, strict=True):
                y = x[j, : length + 1] if dim is None else r.observations[j, : length + 1, dim]
                label = (labels[i] if labels else f"skill {i}") if j == 0 and dim is None else None
                ax.plot(t, y, color=colour, lw=0.8, alpha=0.7, label=label)
    for ax, (name, _) in zip(axes, rows, strict=True):
        ax.set_ylabel(name, fontsize=8)
    axes[-1].set_xlabel("step", fontsize=8)
    axes[0].legend(fontsize=7, loc="best")
    return _save(fig, path, title, dpi=90)


def kitchen_figure(
    path: Path,
    env_id: str,
    rollouts: list[Any],
    *,
    labels: list[str] | None = None,
    title: str = "",
    frames: int = 6,
) -> Path:
    """A strip per skill: rendered frames of its first closed-loop episode at evenly
    spaced steps, each titled with its step and the tasks done by then."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from didi_cli.envs.kitchen import TASKS, completions
    from didi_cli.report.video import replay_frames

    k = len(rollouts)
    fig, axes = plt.subplots(
        k, frames, figsize=(1.9 * frames, 2.1 * k), squeeze=False, layout="constrained"
    )
    for i, r in enumerate(rollouts):
        states = r.observations[0, : int(r.lengths[0]) + 1]
        steps = np.linspace(0, len(states) - 1, frames).round().astype(int)
        images = replay_frames(env_id, states[steps], size=160) or []
        done = np.maximum.accumulate(completions(states), axis=0)
        for ax, t, image in zip(axes[i], steps.tolist(), images, strict=False):
            ax.imshow(image)
            ax.set_xticks([])
            ax.set_yticks([])
            tasks = ", ".join(TASKS[j] for j in np.flatnonzero(done[t])) or "-"
            ax.set_title(f"step {t}: {tasks}", fontsize=6)
        colour = plt.get_cmap("tab10")(i % 10)
        axes[i][0].set_ylabel(labels[i] if labels else f"skill {i}", fontsize=8, color=colour)
    return _save(fig, path, title or "each skill's first closed-loop episode", dpi=90)


def skills_grid(
    path: Path,
    rows: list[tuple[str, npt.NDArray[np.floating]]],
    *,
    env_id: str | None,
    title: str = "",
) -> Path:
    """A row per method, a column per skill: each skill's generated segments (as in
    ``skills_figure``'s top row), so methods compare at a glance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from didi_cli.envs import push_shape

    cols = max(seg.shape[0] for _, seg in rows)
    fig, axes = plt.subplots(
        len(rows), cols, figsize=(2.4 * cols, 2.5 * len(rows)), squeeze=False, layout="constrained"
    )
    shape = push_shape(env_id)
    for r, (label, segments) in enumerate(rows):
        for i in range(cols):
            ax = axes[r][i]
            if i < segments.shape[0]:
                _draw_paths(ax, list(segments[i]), plt.get_cmap("tab10")(i % 10), shape, goal=True)
                ax.set_title(f"{label} | skill {i}", fontsize=7)
            else:
                ax.axis("off")
    _key(fig, cols, None, shape, goal=True)
    return _save(fig, path, title, dpi=80)


def _draw_paths(
    ax: Any,
    paths: list[npt.NDArray[np.floating]],
    colour: Any,
    shape: str | None,
    *,
    poses: tuple[str, ...] = ("start", "end"),
    goal: Any = False,
) -> None:
    """Push: the agent's path (thin), the block's (thick), its start and end poses and,
    with ``goal`` (True: the task's; or a pose), the goal's outline; else the first two
    state dimensions."""
    from matplotlib.patches import Polygon

    for p in paths:  # paths above the poses: the block moves, its start pose stays drawn
        if shape is not None:
            ax.plot(p[:, 0], p[:, 1], color=colour, lw=0.5, alpha=0.5, zorder=3)
            ax.plot(p[:, 2], p[:, 3], color=colour, lw=1.6, alpha=0.8, zorder=3)
        else:
            ax.plot(p[:, 0], p[:, 1], color=colour, lw=1.0, alpha=0.7, zorder=3)
    if shape is not None:
        from didi_cli.envs.shapes import GOAL_POSE, outline_world

        drawn = {"start": (paths[0][0], START_FACE), "end": (paths[0][-1], END_FACE)}
        for pose, face in (drawn[p] for p in poses):
            ax.add_patch(Polygon(outline_world(shape, pose[2:5]), closed=True, fc=face,
                                 ec="k", lw=0.5, alpha=0.5, zorder=1))  # fmt: skip
        if goal is not False and goal is not None:
            where = GOAL_POSE if goal is True else goal
            outline = outline_world(shape, where)
            ax.add_patch(Polygon(outline, closed=True, fc="none", ec=GOAL_EDGE, lw=1.0, ls="--",
                                 zorder=2))  # fmt: skip
        ax.set_xlim(0, 512)
        ax.set_ylim(512, 0)  # image coordinates, as rendered
        ax.set_aspect("equal")
    _edge_axes(ax, workspace=shape is not None)


def _edge_axes(ax: Any, *, workspace: bool) -> None:
    """Ticks and axis names on the left column and the bottom row only: the panels share
    their axes, and repeating them on every panel crowds the paths out."""
    spec = ax.get_subplotspec()
    first_col = spec is None or spec.is_first_col()
    last_row = spec is None or spec.is_last_row()
    ticks = [0, 256, 512] if workspace else None
    for axis, show, name in ((ax.yaxis, first_col, "y"), (ax.xaxis, last_row, "x")):
        if not show:
            axis.set_ticks([])
            continue
        if ticks is not None:
            axis.set_ticks(ticks)
        axis.set_tick_params(labelsize=6)
        axis.set_label_text(f"{name} (px)" if workspace else f"state[{0 if name == 'x' else 1}]",
                            fontsize=7)  # fmt: skip


def _key(fig: Any, k: int, labels: list[str] | None, shape: str | None, *, goal: bool) -> None:
    """The figure's legend: a colour per skill, and for Push what each mark means."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = [
        Line2D(
            [],
            [],
            color=plt.get_cmap("tab10")(i % 10),
            lw=2,
            label=labels[i] if labels else f"skill {i}",
        )
        for i in range(k)
    ]
    if shape is not None:
        handles += [
            Line2D([], [], color="0.3", lw=0.6, label="agent path"),
            Line2D([], [], color="0.3", lw=1.8, label="block path"),
            Patch(fc=START_FACE, ec="k", alpha=0.5, label="block at the start"),
            Patch(fc=END_FACE, ec="k", alpha=0.5, label="block at the end"),
        ]
        if goal:
            handles.append(Patch(fc="none", ec=GOAL_EDGE, ls="--", label="goal pose"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5),
               fontsize=7, frameon=False)  # fmt: skip


def closed_loop_figure(
    path: Path,
    rollouts: list[Any],
    shape: str,
    *,
    starts: int = 3,
    labels: list[str] | None = None,
    title: str = "",
) -> Path:
    """A row per shared start (episode j of every skill starts alike), a column per skill:
    the goal pose (outline), the start pose (green), the block's path (thick), the agent's
    (thin) and where the block ended (grey), with the episode's best reward."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from didi_cli.envs.shapes import GOAL_POSE
    from didi_cli.eval.closed_loop import max_rewards

    k, n = len(rollouts), min(starts, min(len(r.lengths) for r in rollouts))
    fig, axes = plt.subplots(n, k, figsize=(2.6 * k, 2.7 * n), squeeze=False, layout="constrained")
    for i, r in enumerate(rollouts):
        colour = plt.get_cmap("tab10")(i % 10)
        best = max_rewards(r)
        for j in range(n):
            ax = axes[j][i]
            goal = r.final_info[j].get("goal_pose", GOAL_POSE)
            _draw_paths(ax, [r.observations[j, : r.lengths[j] + 1]], colour, shape, goal=goal)
            name = labels[i] if labels else f"skill {i}"
            ax.set_title(f"{name}\nstart {j}: best reward {best[j]:.2f}", fontsize=7)
    _key(fig, k, labels, shape, goal=True)
    return _save(fig, path, title, dpi=90)


def comparison_figure(path: Path, groups: list[Any], metrics: tuple[str, ...]) -> Path:
    """One bar chart per metric: a bar per (dataset, method) group, the spread over its
    runs as an error bar, grouped by dataset."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [m for m in metrics if any(m in g.mean for g in groups)]
    datasets = list(dict.fromkeys(g.dataset for g in groups))
    methods = list(dict.fromkeys(g.method for g in groups))
    fig, axes = plt.subplots(
        1, len(shown), figsize=(3.2 * len(shown), 3.2), squeeze=False, layout="constrained"
    )
    width = 0.8 / max(len(methods), 1)
    for ax, name in zip(axes[0], shown, strict=True):
        for j, method in enumerate(methods):
            xs, ys, errs = [], [], []
            for i, dataset in enumerate(datasets):
                g = next((g for g in groups if (g.dataset, g.method) == (dataset, method)), None)
                if g is not None and name in g.mean:
                    xs.append(i + (j - (len(methods) - 1) / 2) * width)
                    ys.append(g.mean[name])
                    errs.append(g.std[name])
            ax.bar(xs, ys, width, yerr=errs, label=method, color=plt.get_cmap("tab10")(j % 10))
        ax.set_title(name, fontsize=9)
        ax.set_xticks(range(len(datasets)), datasets, fontsize=7, rotation=20)
        ax.tick_params(axis="y", labelsize=7)
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside right upper", fontsize=7)
    return _save(fig, path, "", dpi=90)


def _save(fig: Any, path: Path, title: str, *, dpi: int) -> Path:
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title, fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def stitch_figure(
    path: Path,
    observations: Sequence[npt.NDArray[np.floating]],
    bounds: list[int],
    skills: list[int],
    *,
    env_id: str | None,
    labels: list[str],
    title: str = "",
) -> Path:
    """A panel per stitched episode: its path coloured by the skill of each stretch (the
    colour a skill has in every other figure), a dot at each switch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from didi_cli.envs import push_shape

    shape = push_shape(env_id)
    n = len(observations)
    fig, axes = plt.subplots(1, n, figsize=(3.0 * n, 3.3), squeeze=False, layout="constrained")
    for ax, obs, label in zip(axes[0], observations, labels, strict=True):
        pieces = [
            obs[bounds[j] : min(bounds[j + 1], len(obs) - 1) + 1]
            for j in range(len(skills))
            if bounds[j] < len(obs)
        ]
        for j, piece in enumerate(pieces):
            colour = plt.get_cmap("tab10")(skills[j] % 10)
            _draw_paths(ax, [piece], colour, shape, goal=True)
            if j:
                dims = (2, 3) if shape is not None else (0, 1)
                ax.plot(*piece[0, list(dims)], "o", color="k", ms=3, zorder=4)
        ax.set_title(label, fontsize=8)
    names = [f"skill {i}" for i in range(max(skills) + 1)]
    _key(fig, len(names), names, shape, goal=True)
    return _save(fig, path, title, dpi=90)


def interpolation_figure(
    path: Path,
    alphas: npt.NDArray[np.floating],
    progress: npt.NDArray[np.floating],
    rollouts: list[Any],
    *,
    env_id: str | None,
    title: str = "",
) -> Path:
    """Left: the paths at each alpha from the first start state, coloured from A (alpha 0)
    to B (alpha 1). Right: each start state's progress from A's outcome to B's, and the
    mean, against alpha."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from didi_cli.envs import push_shape

    shape = push_shape(env_id)
    fig, (left, right) = plt.subplots(1, 2, figsize=(7.0, 3.4), layout="constrained")
    cmap = plt.get_cmap("viridis")
    for alpha, r in zip(alphas, rollouts, strict=True):
        _draw_paths(left, [r.observations[0, : r.lengths[0] + 1]], cmap(float(alpha)), shape)
    left.set_title("first start state, alpha 0 (purple) -> 1 (yellow)", fontsize=8)
    for e in range(progress.shape[1]):
        right.plot(alphas, progress[:, e], color="0.7", lw=0.8)
    right.plot(alphas, progress.mean(1), color="k", lw=2, label="mean")
    right.plot([0, 1], [0, 1], "--", color="tab:red", lw=0.8, label="linear")
    right.set_xlabel("alpha")
    right.set_ylabel("progress from A's outcome to B's")
    right.legend(fontsize=7)
    return _save(fig, path, title, dpi=90)
