"""How the protocol reports a run: the paper's three stages and the per-episode table."""

from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_selfreflect.common.episodes import EpisodeRecord

# Paper's stages (Fig. 3): before any reflection, with reflection, cool-down.
STAGE_NAMES = ("stage 1: episodes 1-9", "stage 2: episodes 10-30", "stage 3: cool-down 31-35")


def stage_summary(records: Sequence[EpisodeRecord], training_episodes: int) -> list[dict[str, Any]]:
    """Average steps of the paper's three stages (the first two scale with ``training_episodes``)."""
    split = max(1, round(training_episodes * 9 / 30))
    bounds = [(1, split), (split + 1, training_episodes), (training_episodes + 1, len(records))]
    stages = []
    for name, (first, last) in zip(STAGE_NAMES, bounds):
        chosen = [r for r in records if first <= r.number <= last]
        if chosen:
            stages.append(
                dict(
                    name=name,
                    first=first,
                    last=last,
                    mean_steps=float(np.mean([r.length for r in chosen])),
                    success_rate=float(np.mean([r.success for r in chosen])),
                )
            )
    return stages


def format_table(records: Sequence[EpisodeRecord], stages: Sequence[dict[str, Any]], seconds: dict[str, float]) -> str:
    """The per-episode table and the stage averages, as the paper reports them."""
    lines = [f"{'ep':>3} {'phase':9} {'steps':>5} {'home':>5} {'oriented':>8} {'DeepNRB':>7} {'oracle':>6}  decision"]
    for r in records:
        truth = r.end_info
        lines.append(
            f"{r.number:>3} {r.phase:9} {r.length:>5} {'yes' if r.success else 'no':>5} "
            f"{'yes' if truth['orientation_ok'] else 'no':>8} {truth['deep_nrb']:7.3f} {truth['oracle_steps']!s:>6}  "
            f"{r.decision or ''}"
        )
    lines.append("")
    for stage in stages:
        lines.append(f"{stage['name']:26s} mean steps {stage['mean_steps']:6.1f}   home {stage['success_rate']:.0%}")
    lines.append(
        f"time: {seconds['total']:.0f} s "
        f"({seconds['preparation']:.0f} s features, {seconds['training']:.0f} s training)"
    )
    return "\n".join(lines)
