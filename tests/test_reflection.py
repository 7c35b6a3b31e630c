"""Learning traces, reflect and rewind (eq. 17, 18), and the decisions of SelfReflectionCallback."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import ScriptedFeatureEnv
from stable_baselines3 import A2C

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import EpisodeRecord, PaperRule, SelfReflectAC, SelfReflectionCallback, paper_hyperparameters


def record(index: int, length: int, success: bool = True) -> EpisodeRecord:
    return EpisodeRecord(index, length, 0.0, success, not success, True, 0, judged_success=success)


def history(lengths: list[int], failed: tuple[int, ...] = ()) -> list[EpisodeRecord]:
    return [record(i, n, i not in failed) for i, n in enumerate(lengths)]


def decide(rule: PaperRule, lengths: list[int], failed: tuple[int, ...] = ()) -> list:
    episodes = history(lengths, failed)
    return [rule(episode, episodes[:i]) for i, episode in enumerate(episodes)]


def test_the_rule_decides_by_the_learners_judgement_not_the_worlds_ground_truth() -> None:
    rule = PaperRule(rewind_after=0)
    past = [record(0, 30), record(1, 20)]
    believed = EpisodeRecord(2, 10, 0.0, False, False, True, 0, judged_success=True)  # a false stop
    doubted = EpisodeRecord(2, 10, 0.0, True, False, True, 0, judged_success=False)
    assert rule(believed, past) == "reflect" and rule(doubted, past) == "rewind"
    never_judged = [EpisodeRecord(i, 10, 0.0, True, False, True, 0) for i in range(2)]
    assert rule(doubted, never_judged) is None  # no past success the learner saw: no rewind yet


def decide_and_record(rule: PaperRule, lengths: list[int], failed: tuple[int, ...] = ()) -> list:
    """As the callback does: each decision is written into the history the next decision sees."""
    episodes = history(lengths, failed)
    for i, episode in enumerate(episodes):
        episode.decision = rule(episode, episodes[:i])
    return [episode.decision for episode in episodes]


def test_ties_with_the_second_shortest_reflect_and_with_the_longest_rewind() -> None:
    rule = PaperRule(rewind_after=2)
    # 60 ties the second-smallest of (50, 60, 90): reflect.
    assert decide(rule, [50, 60, 90, 60]) == [None, None, "rewind", "reflect"]
    # 60 ties the longest of (50, 60, 55) and is above the second-smallest 55: rewind.
    assert decide(rule, [50, 60, 55, 60]) == [None, None, "reflect", "rewind"]


def test_consecutive_rewinds_are_limited_by_the_recorded_decisions() -> None:
    growing = [100, 200, 300, 400, 500, 600, 700]
    assert decide_and_record(PaperRule(rewind_after=3), growing) == [None] * 3 + ["rewind", None, "rewind", None]
    two = PaperRule(rewind_after=3, max_consecutive_rewinds=2)
    assert decide_and_record(two, growing) == [None] * 3 + ["rewind", "rewind", None, "rewind"]
    unlimited = PaperRule(rewind_after=3, max_consecutive_rewinds=None)
    assert decide_and_record(unlimited, growing) == [None] * 3 + ["rewind"] * 4


def test_paper_rule_on_a_scripted_sequence() -> None:
    lengths = [80, 60, 70, 55, 90, 500, 40, 58, 95, 45]
    # 70 <= 2nd-smallest(60, 80); 55 <= 70; 90 is the longest after 4 episodes; 500 failed;
    # 40 <= 60; 58 > 55; 95 neither; 45 <= 55.
    expected = [None, None, "reflect", "reflect", "rewind", "rewind", "reflect", None, None, "reflect"]
    assert decide(PaperRule(rewind_after=4), lengths, failed=(5,)) == expected


def test_rewind_waits_for_rewind_after_episodes() -> None:
    lengths = [100, 200, 300, 400, 500, 600]
    assert decide(PaperRule(rewind_after=3), lengths) == [None, None, None, "rewind", "rewind", "rewind"]
    assert decide(PaperRule(rewind_after=0), [100, 200]) == [None, "rewind"]


def test_rewind_of_failures_waits_for_a_first_success_unless_told() -> None:
    lengths = [500, 500, 500, 30, 500]
    failed = (0, 1, 2, 4)
    assert decide(PaperRule(rewind_after=1), lengths, failed) == [None, None, None, "reflect", "rewind"]
    literal = PaperRule(rewind_after=1, rewind_needs_success=False)
    assert decide(literal, lengths, failed) == [None, "rewind", "rewind", "reflect", "rewind"]


def test_after_one_early_success_failures_are_rewound_every_other_episode() -> None:
    # Any past success allows a rewind; at most one in a row (max_consecutive_rewinds=1).
    lengths = [500, 30, 500, 500, 500, 500, 500, 500]
    failed = (0, 2, 3, 4, 5, 6, 7)
    by_default = decide_and_record(PaperRule(rewind_after=1), lengths, failed)
    assert by_default == [None, None, "rewind", None, "rewind", None, "rewind", None]
    no_limit = PaperRule(rewind_after=1, max_consecutive_rewinds=None)
    assert decide_and_record(no_limit, lengths, failed) == [None, None, *["rewind"] * 6]


def test_history_window_forgets_an_early_long_episode() -> None:
    # The paper's episode 22: not rewound because stage one held longer episodes.
    lengths = [400, 300, 60, 50, 40, 45, 120]
    assert decide(PaperRule(rewind_after=2), lengths)[-1] is None
    assert decide(PaperRule(rewind_after=2, history_window=4), lengths)[-1] == "rewind"


def test_reflect_rank_and_early_successes_move_the_bar() -> None:
    lengths = [80, 60, 70, 55, 58, 50]
    # The paper's: <= the second-shortest (from the third episode on).
    assert decide(PaperRule(), lengths) == [None, None, "reflect", "reflect", "reflect", "reflect"]
    # Only new bests: 70 > 60 and 58 > 55 are left; the first one waits for a past episode.
    assert decide(PaperRule(reflect_rank=1), lengths) == [None, "reflect", None, "reflect", None, "reflect"]
    # Reflect on successes before there are enough episodes to compare with; failures never.
    early = PaperRule(reflect_early_successes=True)
    assert decide(early, lengths) == ["reflect", "reflect", "reflect", "reflect", "reflect", "reflect"]
    assert decide(early, [80, 60, 70], failed=(0,)) == [None, "reflect", "reflect"]
    third = PaperRule(reflect_rank=3, reflect_early_successes=True)
    assert decide(third, [80, 60, 70, 85, 75])[-2:] == [None, "reflect"]


def test_paper_rule_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="rewind_after"):
        PaperRule(rewind_after=-1)
    with pytest.raises(ValueError, match="reflect_rank=0 must be >= 1"):
        PaperRule(reflect_rank=0)
    with pytest.raises(ValueError, match="history_window"):
        PaperRule(history_window=1)


def episode_env(steps: int = 6) -> ScriptedFeatureEnv:
    rng = np.random.default_rng(2)
    return ScriptedFeatureEnv(rng.uniform(0, 1, (steps + 1, 4)), rng.uniform(-0.2, 0.5, steps))


def model_on(
    env: gym.Env, paper: bool = True, learning: bool = True, cooldown_traces: bool = False, **kwargs
) -> SelfReflectAC:
    """
    SelfReflectAC in the paper's configuration (or with the defaults) and exact greedy actions;
    ``learning`` and ``cooldown_traces`` set its two switches.
    """
    common = dict(exploration_initial_eps=0.0, exploration_final_eps=0.0, seed=0, **kwargs)
    if paper:
        hyperparameters = paper_hyperparameters(
            learning_rate=0.8, actor_learning_rate=5.0, policy_kwargs=dict(actor_init_std=0.3)
        )
        common = {**hyperparameters, **common}
    model = SelfReflectAC("BlendedPolicy", env, **common)
    model.learning_enabled, model.cooldown_learning_traces = learning, cooldown_traces
    return model


def flat(params: list[th.nn.Parameter]) -> np.ndarray:
    return th.cat([p.detach().reshape(-1) for p in params]).numpy().copy() if params else np.zeros(0)


def parameters(model: SelfReflectAC) -> np.ndarray:
    return flat(list(model.policy.parameters()))


def test_rewind_with_rho_one_restores_the_start_of_episode() -> None:
    model = model_on(episode_env())
    start = parameters(model)
    model.learn(6, callback=SelfReflectionCallback(decision_fn=lambda episode, past: "rewind"))
    assert model.n_rewound == 1 and model.episode_history[0].decision == "rewind"
    after = parameters(model)
    assert np.abs(after - start).max() < 1e-6
    assert model.critic_learning_trace.abs().sum() == 0


@pytest.mark.parametrize(("rho", "paper"), [(1.0, True), (0.9, True), (0.9, False)])
def test_reflect_adds_exactly_the_learning_trace(rho: float, paper: bool) -> None:
    model = model_on(episode_env(), paper=paper, rho=rho)
    groups = (model.policy.critic_parameters(), model.policy.actor_parameters())
    start = [flat(group) for group in groups]
    model.learn(6)
    end = [flat(group) for group in groups]
    # The learning traces hold the sum of the episode's updates, i.e. end − start.
    for learning_trace, before, after in zip((model.critic_learning_trace, model.actor_learning_trace), start, end):
        np.testing.assert_allclose(learning_trace.numpy(), after - before, atol=1e-6)
    assert np.abs(end[1] - start[1]).max() > 1e-3
    model.reflect()
    for group, before, after in zip(groups, start, end):
        np.testing.assert_allclose(flat(group), rho * after + (after - before), atol=1e-5)
    assert model.episode_history[-1].decision == "reflect"
    with pytest.raises(RuntimeError, match="no finished learning episode"):
        model.reflect()


@pytest.mark.parametrize("rho", [1.0, 0.8])
def test_rewind_divides_by_rho(rho: float) -> None:
    model = model_on(episode_env(), rho=rho)
    start = parameters(model)
    model.learn(6)
    end = parameters(model)
    model.rewind()
    np.testing.assert_allclose(parameters(model), (end - (end - start)) / rho, atol=1e-5)


def test_reflect_or_rewind_before_any_episode_is_an_error() -> None:
    model = model_on(episode_env())
    for decide_now, name in ((model.reflect, "reflect"), (model.rewind, "rewind")):
        with pytest.raises(RuntimeError, match=f"cannot {name}"):
            decide_now()


def test_callback_applies_the_paper_rule_during_training() -> None:
    model = SelfReflectAC(
        "BlendedPolicy", gym.make("GridHoming-v0", step_reward=0.07), seed=0, **paper_hyperparameters()
    )
    seen = []

    def spy(episode: EpisodeRecord, past: list[EpisodeRecord]):
        decision = PaperRule(rewind_after=3)(episode, past)
        seen.append((episode.index, episode.length, decision))
        return decision

    model.learn(3000, callback=SelfReflectionCallback(decision_fn=spy))
    assert len(seen) == len(model.episode_history) > 10
    assert [d for _, _, d in seen] == [e.decision for e in model.episode_history]
    assert model.n_reflected == sum(d == "reflect" for _, _, d in seen) > 0
    assert model.n_rewound == sum(d == "rewind" for _, _, d in seen)


@pytest.mark.parametrize(("allow_reflect", "allow_rewind"), [(True, False), (False, True)])
def test_ablation_switches(allow_reflect: bool, allow_rewind: bool) -> None:
    model = model_on(episode_env())
    callback = SelfReflectionCallback(
        decision_fn=lambda e, past: "reflect" if e.index % 2 == 0 else "rewind",
        allow_reflect=allow_reflect,
        allow_rewind=allow_rewind,
    )
    model.learn(24, callback=callback)
    assert model.n_reflected == (2 if allow_reflect else 0)
    assert model.n_rewound == (2 if allow_rewind else 0)


def test_decision_function_returning_garbage_is_an_error() -> None:
    model = model_on(episode_env())
    with pytest.raises(ValueError, match="'forget'"):
        model.learn(6, callback=SelfReflectionCallback(decision_fn=lambda e, past: "forget"))


def test_rule_settings_beside_a_decision_function_are_an_error_not_ignored() -> None:
    with pytest.raises(ValueError, match=r"rewind_after=2, history_window=4: settings of the paper's rule"):
        SelfReflectionCallback(rewind_after=2, history_window=4, decision_fn=PaperRule())
    # Left at their defaults they say nothing, and the function is the one used.
    rule = PaperRule(reflect_rank=1)
    assert SelfReflectionCallback(decision_fn=rule).decision_fn is rule


def test_callback_refuses_other_algorithms() -> None:
    with pytest.raises(TypeError, match="SelfReflectAC"):
        A2C("MlpPolicy", gym.make("GridHoming-v0"), n_steps=5).learn(5, callback=SelfReflectionCallback())


def test_cool_down_episodes_are_recorded_but_never_decided() -> None:
    model = model_on(episode_env(), learning=False)
    start = parameters(model)
    model.learn(12, callback=SelfReflectionCallback(decision_fn=lambda e, past: "reflect"))
    assert [e.learned for e in model.episode_history] == [False, False]
    assert model.n_reflected == 0
    np.testing.assert_array_equal(parameters(model), start)


def test_reflect_after_keeps_the_first_episodes_unreflected() -> None:
    lengths = [90, 80, 70, 60, 50, 40]
    assert decide(PaperRule(rewind_after=10), lengths) == [None, None, "reflect", "reflect", "reflect", "reflect"]
    assert decide(PaperRule(rewind_after=10, reflect_after=4), lengths) == [None] * 4 + ["reflect", "reflect"]
    with pytest.raises(ValueError, match="reflect_after"):
        PaperRule(reflect_after=-2)


def test_a_cool_down_episode_with_kept_traces_can_be_reflected_on_not_rewound() -> None:
    model = model_on(episode_env(), learning=False, cooldown_traces=True)
    start = parameters(model)
    model.learn(6)
    assert np.array_equal(parameters(model), start), "a cool-down applies nothing"
    learned = model.actor_learning_trace.clone()
    assert model.decision_pending and learned.abs().sum() > 0
    with pytest.raises(RuntimeError, match="cannot rewind a cool-down episode"):
        model.rewind()
    model.reflect()
    np.testing.assert_allclose(
        parameters(model)[: learned.numel()], start[: learned.numel()] + learned.numpy(), atol=1e-6
    )
    # The callback reflects on it when its rule says so, and never rewinds it.
    model = model_on(episode_env(), learning=False, cooldown_traces=True)
    model.learn(12, callback=SelfReflectionCallback(decision_fn=lambda e, past: "rewind" if e.index else "reflect"))
    assert [e.decision for e in model.episode_history] == ["reflect", None]


class Recorded(gym.Wrapper):
    """Keeps the actions taken, and says ``collided`` on the steps listed in ``bumps``."""

    def __init__(self, env: gym.Env, bumps: tuple[int, ...] = ()) -> None:
        super().__init__(env)
        self.actions: list[int] = []
        self.bumps = bumps

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "collided": len(self.actions) in self.bumps}
        self.actions.append(int(action))
        return observation, reward, terminated, truncated, info


def replayed(w: np.ndarray, b: np.ndarray, env: Recorded, steps: list[int], sweeps: int, gamma: float) -> tuple:
    """Numpy reference: backward sweeps of one-step Q-learning with the l2-bounded step (α = 1, κ = 2)."""
    w, b = w.copy(), b.copy()
    features, rewards = env.unwrapped.features.astype(np.float64), env.unwrapped.rewards
    for _ in range(sweeps):
        for t in reversed(steps):
            a = env.actions[t]
            terminal = t == len(rewards) - 1
            target = rewards[t] + (0.0 if terminal else gamma * (w @ features[t + 1] + b).max())
            delta = target - (w[a] @ features[t] + b[a])
            step = 1.0 / max(1.0, 1.0 * 2.0 * (features[t] @ features[t] + 1.0))
            w[a] += step * delta * features[t]
            b[a] += step * delta
    return w, b


def linear_model(env: gym.Env) -> SelfReflectAC:
    kwargs = dict(policy_kwargs=dict(net_arch=[], normalize_features=False), scale_rewards=False)
    return model_on(env, paper=False, **kwargs)


def actor_layer(model: SelfReflectAC) -> tuple[np.ndarray, np.ndarray]:
    layer = model.policy.actor_net[0]
    return layer.weight.detach().double().numpy().copy(), layer.bias.detach().double().numpy().copy()


@pytest.mark.parametrize("sweeps", [1, 3])
def test_reflect_by_replay_sweeps_the_stored_chain_backwards(sweeps: int) -> None:
    env = Recorded(episode_env())
    model = linear_model(env)
    model.record_chain = True
    model.learn(6)
    w, b = actor_layer(model)
    model.reflect(replay_sweeps=sweeps)
    expected = replayed(w, b, env, list(range(6)), sweeps, model.gamma)
    for got, want in zip(actor_layer(model), expected):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    assert np.abs(expected[0] - w).max() > 1e-3, "the replay changed the actor"
    assert model.n_reflected == 1 and model.episode_history[-1].decision == "reflect"
    assert model.actor_learning_trace.abs().sum() == 0


def imitated(w: np.ndarray, b: np.ndarray, env: Recorded, sweeps: int, gamma: float) -> tuple:
    """Numpy reference of self-imitation: backward sweeps towards each step's own discounted return,
    only where the return is above Q(s, a) (the l2-bounded step, α = 1, κ = 2); and how many steps
    were above and below."""
    w, b = w.copy(), b.copy()
    features, rewards = env.unwrapped.features.astype(np.float64), env.unwrapped.rewards
    returns = np.zeros(len(rewards))
    following = 0.0
    for t in reversed(range(len(rewards))):
        following = rewards[t] + gamma * following
        returns[t] = following
    above = below = 0
    for _ in range(sweeps):
        for t in reversed(range(len(rewards))):
            a = env.actions[t]
            gap = returns[t] - (w[a] @ features[t] + b[a])
            above, below = above + (gap > 0), below + (gap <= 0)
            step = 1.0 / max(1.0, 1.0 * 2.0 * (features[t] @ features[t] + 1.0))
            w[a] += step * max(gap, 0.0) * features[t]
            b[a] += step * max(gap, 0.0)
    return w, b, above, below


@pytest.mark.parametrize("sweeps", [1, 3])
def test_self_imitation_learns_the_episodes_return_where_it_is_above_the_value(sweeps: int) -> None:
    env = Recorded(episode_env())
    model = linear_model(env)
    model.record_chain = True
    model.learn(6)
    with th.no_grad():  # one action's values above the episode's return: those steps learn nothing
        model.policy.actor_net[0].bias[env.actions[0]] += 5.0
    w, b = actor_layer(model)
    model.reflect(replay_sweeps=sweeps, replay_target="return")
    *expected, above, below = imitated(w, b, env, sweeps, model.gamma)
    for got, want in zip(actor_layer(model), expected):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    assert above > 0 and below > 0, "the episode has steps on both sides of its return"
    with pytest.raises(ValueError, match="replay_target='mc'"):
        SelfReflectionCallback(replay_sweeps=1, replay_target="mc")


def test_a_rewind_can_keep_what_the_bumps_taught() -> None:
    env = Recorded(episode_env(), bumps=(1, 4))
    model = linear_model(env)
    model.record_chain = True
    start = actor_layer(model)
    model.learn(6)
    model.rewind(keep_bumps=True)
    expected = replayed(*start, env, [1, 4], 1, model.gamma)
    for got, want in zip(actor_layer(model), expected):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    assert model.n_rewound == 1


def test_replay_needs_the_chain_and_the_callback_keeps_it() -> None:
    model = linear_model(Recorded(episode_env()))
    model.learn(6)
    with pytest.raises(RuntimeError, match="transitions were not kept"):
        model.reflect(replay_sweeps=2)
    model.reflect()  # the learning-trace form still works
    replaying = linear_model(Recorded(episode_env()))
    replaying.learn(6, callback=SelfReflectionCallback(decision_fn=lambda episode, past: "reflect", replay_sweeps=2))
    assert replaying.record_chain and replaying.n_reflected == 1
    assert not np.allclose(parameters(replaying), parameters(model)), "replay is not the learning-trace form"
    with pytest.raises(ValueError, match="replay_sweeps=-1"):
        SelfReflectionCallback(replay_sweeps=-1)
