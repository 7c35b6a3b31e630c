"""The paper's figures: steps per episode with reflect/rewind marks (Fig. 3), learned parameters (Fig. 4)."""

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from sb3_selfreflect.common.episodes import EpisodeRecord
from sb3_selfreflect.envs.actions import action_name
from sb3_selfreflect.selfreflect_ac.policies import BlendedPolicy


def steps_figure(records: Sequence[EpisodeRecord], stages: Sequence[dict[str, Any]], title: str = "") -> Figure:
    """
    Fig. 3: steps of every episode, reflect (green) and rewind (red) marks, failures hatched, and
    each stage's average as a dashed red bar.

    :param records: the episodes
    :param stages: ``{"name", "first", "last", "mean_steps"}`` per stage (episode numbers, 1-based)
    :param title: figure title
    """
    figure = Figure(figsize=(9, 4))
    axis = figure.subplots()
    episodes = np.array([r.number for r in records])
    steps = np.array([r.length for r in records])
    colours = ["#7fa7d9" if r.learned else "#f2b35e" for r in records]
    bars = axis.bar(episodes, steps, color=colours, edgecolor="#333333", linewidth=0.5)
    marks = {"reflect": ("v", "#2a9d3f"), "rewind": ("x", "#d62828")}
    for bar, record in zip(bars, records):
        if not record.success:
            bar.set_hatch("//")
        if record.decision is not None:
            marker, colour = marks[record.decision]
            axis.plot(record.number, record.length + 0.02 * steps.max(), marker, color=colour, markersize=9)
    for stage in stages:
        axis.hlines(stage["mean_steps"], stage["first"] - 0.4, stage["last"] + 0.4, colors="#d62828", linestyles="--")
        axis.text(stage["first"], stage["mean_steps"], f" {stage['mean_steps']:.1f}", color="#d62828", va="bottom")
    axis.set_xlabel("episode")
    axis.set_ylabel("steps")
    axis.set_title(title or "Steps per episode (▼ reflect, × rewind, hatched: not home; orange: cool-down)")
    axis.set_xlim(0.3, episodes.max() + 0.7)
    figure.tight_layout()
    return figure


def parameters_figure(policy: BlendedPolicy) -> Figure:
    """
    Fig. 4: the actor layer's weights per action (left) and the size of each action's weights next
    to its critic weight (right).

    :param policy: a trained :class:`BlendedPolicy`
    """
    theta = policy.actor_layer().weight.detach().cpu().numpy()
    w = policy.critic_net.weight.detach().cpu().numpy().ravel()
    names = [action_name(i) for i in range(len(theta))]
    figure = Figure(figsize=(11, 4))
    left, right = figure.subplots(1, 2, gridspec_kw=dict(width_ratios=[3, 1]))
    for row, name in zip(theta, names):
        left.plot(row, label=name, linewidth=1)
    left.set_xlabel("feature")
    left.set_ylabel("actor weight θ(i, k)")
    left.legend()
    positions = np.arange(len(theta))
    right.bar(positions - 0.2, np.abs(theta).sum(axis=1), width=0.4, label="Σ_k |θ(i, k)|")
    right.bar(positions + 0.2, w, width=0.4, label="critic w(i)")
    right.set_xticks(positions, names)
    right.legend(fontsize=8)
    figure.suptitle("Learned parameters of the actor and the critic")
    figure.tight_layout()
    return figure


def save(figure: Figure, path: str | Path) -> Path:
    """Write a figure as PNG."""
    path = Path(path)
    figure.savefig(path, dpi=110)
    return path
