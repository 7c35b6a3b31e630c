"""Deciding, at each episode end, whether to reflect on the episode, rewind it, or leave it."""

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_selfreflect.common.episodes import Decision, EpisodeRecord
from sb3_selfreflect.selfreflect_ac.selfreflect_ac import REPLAY_TARGETS, SelfReflectAC

DecisionFn = Callable[[EpisodeRecord, Sequence[EpisodeRecord]], Decision]


@dataclass(frozen=True)
class PaperRule:
    """
    The paper's rule (§III.A), as a decision function ``rule(episode, past_episodes)``.

    - reflect when the episode reached the goal and its length is ≤ the second-smallest length of
      the past episodes compared with (so at least two of them are needed; ``reflect_rank``);
    - rewind when it failed, or when it is at least as long as the longest of them; only once
      ``rewind_after`` episodes have passed (the paper's j initial non-reversing episodes).

    Two guards, on by default, keep rewinds from locking the agent into a failure (a rewind brings
    back the parameters the episode started from; if those fail, rewinding again replays the same
    failure, for ever in a deterministic world): ``rewind_needs_success`` waits for a first
    success, and ``max_consecutive_rewinds`` keeps the learning of a bad episode that started
    from parameters a rewind just restored. ``PaperRule(rewind_needs_success=False,
    max_consecutive_rewinds=None)`` is the paper's rule to the letter.

    Success is the learner's own judgement (:attr:`EpisodeRecord.judged_success`), never the
    world's ground truth.

    :param rewind_after: number of initial episodes that are never rewound (the paper's j)
    :param reflect_after: number of initial episodes that are never reflected on (the paper's
        stage 1: no reflection before episode 10, ``reflect_after=9``)
    :param history_window: compare with the last N episodes only (the paper's proposed fix: an
        early very long episode no longer shields later bad ones); ``None``: all past episodes
    :param rewind_needs_success: rewind only once a past episode has succeeded
    :param max_consecutive_rewinds: at most this many rewinds in a row (``None``: no limit)
    :param reflect_rank: reflect when the length is ≤ the ``reflect_rank``-th smallest of the
        lengths compared with (the paper's: 2; 1, only an episode as short as the shortest yet)
    :param reflect_early_successes: reflect on a success while fewer than ``reflect_rank`` past
        episodes can be compared with (the missing lengths taken as unbounded); ``False``, the
        paper's reading, waits for them
    """

    rewind_after: int = 5
    reflect_after: int = 0
    history_window: int | None = None
    rewind_needs_success: bool = True
    max_consecutive_rewinds: int | None = 1
    reflect_rank: int = 2
    reflect_early_successes: bool = False

    def __post_init__(self) -> None:
        for name in ("rewind_after", "reflect_after"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 0")
        if self.reflect_rank < 1:
            raise ValueError(f"reflect_rank={self.reflect_rank!r} must be >= 1")
        if self.history_window is not None and self.history_window < 2:
            raise ValueError(f"history_window={self.history_window!r} must be >= 2 (or None for all episodes)")
        if self.max_consecutive_rewinds is not None and self.max_consecutive_rewinds < 1:
            raise ValueError(f"max_consecutive_rewinds={self.max_consecutive_rewinds!r} must be >= 1 (or None)")

    def __call__(self, episode: EpisodeRecord, past: Sequence[EpisodeRecord]) -> Decision:
        compared = past[-self.history_window :] if self.history_window is not None else past
        lengths = sorted(e.length for e in compared)
        may_rewind = (
            len(past) >= self.rewind_after
            and (not self.rewind_needs_success or any(e.judged_success for e in past))
            and (self.max_consecutive_rewinds is None or self._trailing_rewinds(past) < self.max_consecutive_rewinds)
        )
        if not episode.judged_success:
            return "rewind" if may_rewind else None
        if len(past) >= self.reflect_after and (
            episode.length <= lengths[self.reflect_rank - 1]
            if len(lengths) >= self.reflect_rank
            else self.reflect_early_successes
        ):
            return "reflect"
        if may_rewind and lengths and episode.length >= lengths[-1]:
            return "rewind"
        return None

    @staticmethod
    def _trailing_rewinds(past: Sequence[EpisodeRecord]) -> int:
        count = 0
        for episode in reversed(past):
            if episode.decision != "rewind":
                break
            count += 1
        return count


class SelfReflectionCallback(BaseCallback):
    """
    At each episode end of a :class:`SelfReflectAC`, ask a decision function what to do with the
    episode's learning and do it: :meth:`SelfReflectAC.reflect`, :meth:`SelfReflectAC.rewind`, or
    nothing. Episodes with learning switched off (cool-down) are left alone, unless the model keeps
    their learning traces (``cooldown_learning_traces``): then they may be reflected on, never rewound.

    :param rewind_after: the paper's j (see :class:`PaperRule`, as the next four; with
        ``decision_fn``, these keep their defaults: another value is an error)
    :param reflect_after: no reflection in the first N episodes
    :param history_window: compare with the last N episodes only
    :param reflect_rank: reflect on an episode as short as the N-th shortest compared with
    :param reflect_early_successes: reflect on successes before ``reflect_rank`` past episodes can
        be compared with
    :param decision_fn: your own rule, ``fn(episode, past_episodes) -> "reflect" | "rewind" | None``
        (default: :class:`PaperRule`)
    :param allow_reflect: carry out reflect decisions (``False``: the rewind-only ablation)
    :param allow_rewind: carry out rewind decisions (``False``: the reflect-only ablation)
    :param replay_sweeps: how a good episode is learned again (:meth:`SelfReflectAC.reflect`):
        ``0``, the paper's learning traces re-added once (eq. 17); ``N > 0``, N backward sweeps over
        the episode's stored chain of transitions with targets recomputed (the paper's other form)
    :param replay_target: what a replayed reflection learns towards: ``"td"`` (r + γ V(s')) or
        ``"return"`` (the episode's return where it is above the value: self-imitation)
    :param rewind_keeps_bumps: after a rewind, learn again the episode's steps that bumped into
        something (:meth:`SelfReflectAC.rewind`)
    :param verbose: 1 prints each decision
    """

    model: SelfReflectAC

    def __init__(
        self,
        rewind_after: int = 5,
        reflect_after: int = 0,
        history_window: int | None = None,
        reflect_rank: int = 2,
        reflect_early_successes: bool = False,
        decision_fn: DecisionFn | None = None,
        allow_reflect: bool = True,
        allow_rewind: bool = True,
        replay_sweeps: int = 0,
        replay_target: str = "td",
        rewind_keeps_bumps: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        rule: dict[str, Any] = dict(
            rewind_after=rewind_after,
            reflect_after=reflect_after,
            history_window=history_window,
            reflect_rank=reflect_rank,
            reflect_early_successes=reflect_early_successes,
        )
        if decision_fn is not None:
            defaults = PaperRule()
            ignored = {name: value for name, value in rule.items() if value != getattr(defaults, name)}
            if ignored:
                raise ValueError(
                    f"{', '.join(f'{k}={v!r}' for k, v in ignored.items())}: settings of the paper's rule, "
                    "which decision_fn replaces (give them to PaperRule, or leave them out)"
                )
        if replay_sweeps < 0:
            raise ValueError(f"replay_sweeps={replay_sweeps!r} must be >= 0")
        if replay_target not in REPLAY_TARGETS:
            raise ValueError(f"replay_target={replay_target!r} is unknown; expected one of {REPLAY_TARGETS}")
        self.decision_fn: DecisionFn = PaperRule(**rule) if decision_fn is None else decision_fn
        self.allow_reflect = allow_reflect
        self.allow_rewind = allow_rewind
        self.replay_sweeps = replay_sweeps
        self.replay_target = replay_target
        self.rewind_keeps_bumps = rewind_keeps_bumps

    def _init_callback(self) -> None:
        if not isinstance(self.model, SelfReflectAC):
            raise TypeError(
                "SelfReflectionCallback works with SelfReflectAC (it needs learning traces), "
                f"got {type(self.model).__name__}"
            )
        self.model.record_chain = bool(self.replay_sweeps or self.rewind_keeps_bumps)

    def _on_step(self) -> bool:
        if not self.locals["dones"][0] or not self.model.decision_pending:
            return True
        history = self.model.episode_history
        episode = history[-1]
        decision = self.decision_fn(episode, history[:-1])
        if decision not in ("reflect", "rewind", None):
            raise ValueError(f"the decision function returned {decision!r}; expected 'reflect', 'rewind' or None")
        if decision == "reflect" and self.allow_reflect:
            self.model.reflect(self.replay_sweeps, self.replay_target)
        elif decision == "rewind" and self.allow_rewind and episode.learned:
            self.model.rewind(self.rewind_keeps_bumps)
        else:
            return True
        if self.verbose >= 1:
            print(f"episode {episode.index}: {decision} (length {episode.length}, success {episode.judged_success})")
        return True
