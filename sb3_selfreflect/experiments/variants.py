"""
The protocol's variants: each a name and its settings over the protocol's defaults
(:class:`~sb3_selfreflect.experiments.protocol.ProtocolConfig`), what ``scripts/bench_protocol.py``
runs side by side and the results page's rows name.
"""

from dataclasses import asdict
from typing import Any

from sb3_selfreflect.experiments.protocol import REFLECTION_PRESET, ProtocolConfig
from sb3_selfreflect.vision.home_test import HOME_VIEWS
from sb3_selfreflect.vision.simulated import FeatureFit

# The first home views (beside home over 60 degrees) and near misses from 0.45 m: the reach of the
# home test bench, and 12 false stops in 350 protocol episodes.
FIRST_HOME_VIEWS: dict[str, Any] = dict(
    near_miss_radii=(0.45, 0.55, 0.7),
    home_views=(asdict(HOME_VIEWS[0]), asdict(HOME_VIEWS[1]), {**asdict(HOME_VIEWS[2]), "spread": 60.0, "n": 7}),
)


def reflection(**changes: Any) -> dict[str, Any]:
    """The protocol's reflection (:data:`REFLECTION_PRESET`) with ``changes``."""
    return {**REFLECTION_PRESET, **changes}


VARIANTS: dict[str, dict[str, Any]] = {
    # The protocol's SelfReflectAC: the constructor's defaults (Watkins's Q(λ), accumulating traces)
    # on the paper's reward mix, ε 0.05 from the start, reflecting by replay and rewinding
    # (REFLECTION_PRESET), in the protocol's world (the robot's reflex on). A variant's "world"
    # entry overrides the world's keywords; the rows of the results page name the commit they ran at.
    "SelfReflectAC (reflect + rewind)": {},
    "SelfReflectAC, no reflection": dict(reflection_kwargs=None),
    # The world without the robot's reactive behaviour: a bump is only penalised.
    "SelfReflectAC, no reflex": dict(world=dict(reflex=None)),
    # The reflex's side rules beside the default coin.
    "SelfReflectAC, reflex turns away": dict(world=dict(reflex=dict(side="away"))),
    "SelfReflectAC, reflex turns to the freer side": dict(world=dict(reflex=dict(side="freer"))),
    "SelfReflectAC, reflect only": dict(reflection_kwargs=reflection(allow_rewind=False)),
    "SelfReflectAC, rewind only": dict(reflection_kwargs=reflection(allow_reflect=False)),
    # The defaults' traces accumulate; the paper's are conjugate.
    "SelfReflectAC, conjugate traces": dict(algo_kwargs=dict(trace_mode="conjugate")),
    # The paper's stage 1 without reflection (episodes 1-9).
    "SelfReflectAC, no reflection before episode 10": dict(reflection_kwargs=reflection(reflect_after=9)),
    # The pooled maps h_f(s) beside the similarities in the feature vector.
    "SelfReflectAC, pooled codes": dict(fit=dict(feature_kwargs=dict(include_codes=True))),
    # The first home test: 5 goal views over +-15 deg at 3 distances (15; the default 54).
    "SelfReflectAC, 15 goal views": dict(fit=dict(n_goal_views=5, goal_view_distances=(-0.1, 0.0, 0.15))),
    # A touch sensor: a bump bit after the features.
    "SelfReflectAC, bump feature": dict(observe_bumps=True),
    # The paper's configuration (sigmoid units and critic, conjugate traces, ε from 0.3) on the
    # shifted reward, reflecting as the paper does (eq. 17).
    "SelfReflectAC, paper configuration": dict(paper_configuration=True, reflection_kwargs={}),
    # The paper's layers: the actor reads the features directly (no hidden layers), the class
    # scripts/imitate_oracle.py shows can get home.
    "SelfReflectAC, linear actor": dict(algo_kwargs=dict(policy_kwargs=dict(net_arch=[]))),
    # Learning aside, the policy class can get home (scripts/imitate_oracle.py): is 30 episodes the limit?
    "SelfReflectAC, 150 training episodes": dict(training_episodes=150),
    # How a good episode is learned again: the paper's eq. 17 (its learning traces re-added, the
    # protocol's default before issue 41), replay with 1 or 5 sweeps (the default 3), self-imitation
    # (towards the episode's own return, where above the value); and a rewind that keeps what the
    # bumps taught.
    "SelfReflectAC, paper's reflection": dict(reflection_kwargs={}),
    "SelfReflectAC, replay x1": dict(reflection_kwargs=reflection(replay_sweeps=1)),
    "SelfReflectAC, replay x5": dict(reflection_kwargs=reflection(replay_sweeps=5)),
    "SelfReflectAC, self-imitation": dict(reflection_kwargs=reflection(replay_sweeps=1, replay_target="return")),
    "SelfReflectAC, self-imitation x3": dict(reflection_kwargs=reflection(replay_target="return")),
    "SelfReflectAC, replay, rewind keeps bumps": dict(reflection_kwargs=reflection(rewind_keeps_bumps=True)),
    # Which good episodes are reflected on: from the first success on (the first two episodes
    # have nothing to compare with), only an episode as short as the shortest yet (the paper's:
    # the second-shortest), or compared with the last 5 episodes only (the paper's §III window,
    # which also rewinds a late long episode).
    "SelfReflectAC, early reflection": dict(reflection_kwargs=reflection(reflect_early_successes=True)),
    "SelfReflectAC, early reflection, replay x5": dict(
        reflection_kwargs=reflection(reflect_early_successes=True, replay_sweeps=5)
    ),
    "SelfReflectAC, reflect on new bests": dict(reflection_kwargs=reflection(reflect_rank=1)),
    "SelfReflectAC, reflection window 5": dict(reflection_kwargs=reflection(history_window=5)),
    # Stage 1: ε falling from 1.0, 0.3 or 0.1 over the 30 training episodes instead of 0.05 from the
    # start (1.0 with the paper's reflection: the protocol's default before issue 41).
    "SelfReflectAC, epsilon from 1.0": dict(algo_kwargs=dict(exploration_initial_eps=1.0)),
    "SelfReflectAC, no reflection, epsilon from 1.0": dict(
        reflection_kwargs=None, algo_kwargs=dict(exploration_initial_eps=1.0)
    ),
    "SelfReflectAC, paper's reflection, epsilon from 1.0": dict(
        reflection_kwargs={}, algo_kwargs=dict(exploration_initial_eps=1.0)
    ),
    "SelfReflectAC, epsilon from 0.3": dict(algo_kwargs=dict(exploration_initial_eps=0.3)),
    "SelfReflectAC, no reflection, epsilon from 0.3": dict(
        reflection_kwargs=None, algo_kwargs=dict(exploration_initial_eps=0.3)
    ),
    # Longer or shorter eligibility traces than the default λ 0.8: how far back the first
    # episodes' step costs and goal reward reach.
    "SelfReflectAC, lambda 0.95": dict(algo_kwargs=dict(trace_lambda=0.95)),
    "SelfReflectAC, no reflection, lambda 0.95": dict(reflection_kwargs=None, algo_kwargs=dict(trace_lambda=0.95)),
    "SelfReflectAC, lambda 0.6": dict(algo_kwargs=dict(trace_lambda=0.6)),
    "SelfReflectAC, no reflection, lambda 0.6": dict(reflection_kwargs=None, algo_kwargs=dict(trace_lambda=0.6)),
    "SelfReflectAC, epsilon from 0.1": dict(algo_kwargs=dict(exploration_initial_eps=0.1)),
    "SelfReflectAC, no reflection, epsilon from 0.1": dict(
        reflection_kwargs=None, algo_kwargs=dict(exploration_initial_eps=0.1)
    ),
    # A stricter home test than the paper's 0.97 (false stops pass it 0.4-0.6 m from home).
    "SelfReflectAC, goal threshold 0.98": dict(fit=dict(near_miss_radii=None, home_views=None, home_threshold=0.98)),
    # The paper's home test: DeepNRB against the goal views passes 0.97.
    "SelfReflectAC, paper's home test": dict(fit=dict(near_miss_radii=None, home_views=None)),
    "SelfReflectAC, no reflection, paper's home test": dict(
        reflection_kwargs=None, fit=dict(near_miss_radii=None, home_views=None)
    ),
    # The threshold calibrated on the near-miss views, against the goal views only (no home views).
    "SelfReflectAC, calibrated home test": dict(fit=dict(home_views=None)),
    "SelfReflectAC, no reflection, calibrated home test": dict(reflection_kwargs=None, fit=dict(home_views=None)),
    "SelfReflectAC, first home views": dict(fit=FIRST_HOME_VIEWS),
    "SelfReflectAC, no reflection, first home views": dict(reflection_kwargs=None, fit=FIRST_HOME_VIEWS),
    "SB3 A2C": dict(algo="a2c", reflection_kwargs=None),
    "SB3 PPO": dict(algo="ppo", reflection_kwargs=None),
}


def variant_config(name: str, seed: int, world: dict[str, Any]) -> ProtocolConfig:
    """The protocol run of variant ``name``: its settings over the protocol's defaults, on ``world``."""
    settings = dict(VARIANTS[name])
    world = {**world, **settings.pop("world", {})}
    fit = FeatureFit(**settings.pop("fit", {}))
    return ProtocolConfig(seed=seed, env_kwargs=world, fit=fit, **settings)
