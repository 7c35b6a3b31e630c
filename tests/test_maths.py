"""The algorithm's numbers against independent computations: closed forms, numpy, finite differences."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import (
    ScriptedFeatureEnv,
    reference_beta,
    reference_episode,
    reference_policy_episode,
    reference_q_lambda_episode,
    sigmoid,
)
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.torch_layers import FlattenExtractor

from sb3_selfreflect import BlendedPolicy, EligibilityTrace, SelfReflectAC, paper_hyperparameters
from sb3_selfreflect.common.normalization import RewardScaler, RunningMeanVar
from sb3_selfreflect.selfreflect_ac.traces import beta_hestenes_stiefel, beta_polak_ribiere

K, A = 5, 3


def scripted_episode(seed: int = 0, steps: int = 4) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1, (steps + 1, K)), np.array([0.05, -0.1, 0.2, 0.9, 0.3][:steps])


class Recorder(BaseCallback):
    """Keeps δ, traces and parameters after every step."""

    def __init__(self) -> None:
        super().__init__()
        self.steps: list[dict] = []

    def _on_step(self) -> bool:
        policy = self.model.policy
        self.steps.append(
            dict(
                action=int(self.locals["action"]),
                delta=self.locals["td_error"],
                e_w=self.model.critic_trace.trace.numpy().copy(),
                e_theta=self.model.actor_trace.trace.numpy().reshape(A, K).copy(),
                w=policy.critic_net.weight.detach().numpy().ravel().copy(),
                theta=policy.actor_layer().weight.detach().numpy().copy(),
                lambda_critic=self.model.critic_trace.lambda_t,
                lambda_actor=self.model.actor_trace.lambda_t,
                learned_w=self.model.critic_learning_trace.numpy().copy(),
                learned_theta=self.model.actor_learning_trace.numpy().reshape(A, K).copy(),
                exploration_rate=self.model.exploration_rate,
            )
        )
        return True


def make_model(env: ScriptedFeatureEnv, **kwargs) -> SelfReflectAC:
    """The paper's configuration with the reference's step sizes; ``policy_kwargs`` are merged into the paper's."""
    policy_kwargs = {"actor_init_std": 0.5, "critic_init": 0.8, **kwargs.pop("policy_kwargs", {})}
    defaults = dict(
        learning_rate=0.7,
        actor_learning_rate=3.0,
        gamma=0.9,
        trace_lambda=0.8,
        exploration_initial_eps=0.0,
        exploration_final_eps=0.0,
        seed=3,
    )
    return SelfReflectAC(
        "BlendedPolicy", env, **paper_hyperparameters(**{**defaults, **kwargs}, policy_kwargs=policy_kwargs)
    )


def test_closed_form_gradients_equal_autograd() -> None:
    env = ScriptedFeatureEnv(*scripted_episode())
    model = make_model(env)
    policy = model.policy
    obs = th.as_tensor(env.features[1:2])
    q, v = policy(obs)
    grad_w, grad_theta = th.autograd.grad(v[0], [policy.critic_net.weight, policy.actor_layer().weight])
    qn, vn, wn, fn = q.detach().numpy()[0], v.item(), policy.critic_net.weight.detach().numpy()[0], env.features[1]
    np.testing.assert_allclose(grad_w.numpy()[0], vn * (1 - vn) * qn, rtol=1e-5)
    expected = (vn * (1 - vn) * wn * qn * (1 - qn))[:, None] * fn[None, :]
    np.testing.assert_allclose(grad_theta.numpy(), expected, rtol=1e-5, atol=1e-8)


def test_algorithm_gradients_mask_the_winner_only() -> None:
    env = ScriptedFeatureEnv(*scripted_episode())
    model = make_model(env)
    obs = th.as_tensor(env.features[:1])
    action, value, grad_w, grad_theta = model._act_with_gradients(obs, explore=True)
    policy = model.policy
    q = policy.q_values(obs).detach().numpy()[0]
    w = policy.critic_net.weight.detach().numpy()[0]
    full = (value * (1 - value) * w * q * (1 - q))[:, None] * env.features[0][None, :]
    full[np.arange(A) != action] = 0.0
    assert action == int(np.argmax(q))
    np.testing.assert_allclose(grad_theta.numpy().reshape(A, K), full, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(grad_w.numpy(), value * (1 - value) * q, rtol=1e-5)


@pytest.mark.parametrize(
    ("actor_activation", "critic_activation", "critic_head", "layer_norm"),
    [
        ("sigmoid", "sigmoid", "weighted", False),
        ("sigmoid", "linear", "weighted", False),
        ("linear", "linear", "unit", False),
        ("linear", "linear", "unit", True),
    ],
)
def test_hidden_layer_gradients_match_finite_differences(
    actor_activation: str, critic_activation: str, critic_head: str, layer_norm: bool
) -> None:
    th.manual_seed(0)
    space = ScriptedFeatureEnv(*scripted_episode()).observation_space
    policy = BlendedPolicy(
        space,
        ScriptedFeatureEnv(*scripted_episode()).action_space,
        net_arch=[4, 3],
        with_bias=True,
        actor_activation=actor_activation,
        critic_activation=critic_activation,
        critic_head=critic_head,
        layer_norm=layer_norm,
        actor_init_std=0.7,
    ).double()
    obs = th.as_tensor(np.random.default_rng(1).uniform(0, 1, (1, K)))
    params = [param for param in policy.parameters() if param.requires_grad]

    def value() -> th.Tensor:
        # The features extractor casts to float32: go around it to differentiate in float64.
        return policy.value_from_q(policy.actor_net(obs))[0]

    grads = th.autograd.grad(value(), params)
    eps = 1e-6
    for param, grad in zip(params, grads):
        flat = param.data.view(-1)
        numeric = np.empty(flat.numel())
        for i in range(flat.numel()):
            original = flat[i].item()
            flat[i] = original + eps
            up = value().item()
            flat[i] = original - eps
            down = value().item()
            flat[i] = original
            numeric[i] = (up - down) / (2 * eps)
        np.testing.assert_allclose(grad.view(-1).numpy(), numeric, rtol=1e-5, atol=1e-9)


def autograd_value_gradients(policy: BlendedPolicy, obs: th.Tensor, action: int) -> tuple[float, list[th.Tensor]]:
    """V(s) and ∇V(s) by autograd through the policy's own modules, the winner's unit masked as the paper says."""
    features = policy.extract_features(obs, policy.features_extractor)
    if policy.feature_normalizer is not None:
        features = policy.feature_normalizer.normalize(features)
    q = policy.actor_net(features)
    taken = th.tensor([action])
    if policy.critic_head == "weighted":
        mask = th.nn.functional.one_hot(taken, policy.n_actions).to(q)
        q = q.detach() + mask * (q - q.detach())
    value = policy.value_from_q(q, taken)[0]
    params = policy.critic_parameters() + policy.actor_parameters()
    return value.item(), list(th.autograd.grad(value, params))


class _OwnFlatten(FlattenExtractor):
    """A features extractor of the user's: SB3's features path, not the policy's shortcut."""


@pytest.mark.parametrize("env_id", ["FrozenLake-v1", "CartPole-v1"])
def test_the_policys_features_are_sb3s_features_extractors(env_id: str) -> None:
    env = gym.make(env_id)
    env.observation_space.seed(0)
    for extractor in (FlattenExtractor, _OwnFlatten):
        policy = BlendedPolicy(env.observation_space, env.action_space, features_extractor_class=extractor)
        assert policy._flattens == (extractor is FlattenExtractor)
        for seed in range(5):
            obs, _ = policy.obs_to_tensor(env.observation_space.sample())  # preprocess_obs one-hots a Discrete
            policy.feature_normalizer.update(th.randn(policy.features_dim, generator=th.Generator().manual_seed(seed)))
            want = policy.feature_normalizer.normalize(policy.extract_features(obs, policy.features_extractor))
            assert th.equal(policy._features(obs, observe=False), want)
            assert want.shape == (1, policy.features_dim)


@pytest.mark.parametrize("activation_fn", [th.nn.Tanh, th.nn.ReLU, th.nn.Sigmoid])
@pytest.mark.parametrize("layer_norm", [False, True])
@pytest.mark.parametrize(
    ("actor_activation", "critic_activation", "critic_head"),
    [("linear", "linear", "unit"), ("sigmoid", "sigmoid", "weighted"), ("linear", "sigmoid", "weighted")],
)
def test_the_policys_own_gradients_are_autograds_to_the_bit(
    activation_fn: type[th.nn.Module], layer_norm: bool, actor_activation: str, critic_activation: str, critic_head: str
) -> None:
    env = gym.make("CartPole-v1")
    kwargs = dict(
        activation_fn=activation_fn,
        layer_norm=layer_norm,
        actor_activation=actor_activation,
        critic_activation=critic_activation,
        critic_head=critic_head,
        actor_init_std=0.5,
    )
    model = SelfReflectAC("BlendedPolicy", env, seed=3, policy_kwargs=kwargs)
    model.learn(150)  # feature statistics and weights away from their initial values
    policy = model.policy
    assert policy._layers is not None
    obs = th.as_tensor(np.random.default_rng(4).normal(size=(1, 4)), dtype=th.float32)
    for action in range(policy.n_actions):
        q, forward_pass = policy.forward_for_gradients(obs)
        params = policy.critic_parameters() + policy.actor_parameters()
        gradients = {param: th.full_like(param, np.nan) for param in params}
        value = policy.value_gradients(q, forward_pass, action, gradients)
        want_value, want = autograd_value_gradients(policy, obs, action)
        assert value == want_value
        for param, grad in zip(params, want):
            assert th.equal(gradients[param], grad), tuple(param.shape)
        assert th.equal(q, policy.actor_net(policy.feature_normalizer.normalize(obs)).detach())


@pytest.mark.parametrize("activation_fn", [th.nn.Tanh, th.nn.ReLU, th.nn.ELU])
@pytest.mark.parametrize("layer_norm", [False, True])
@pytest.mark.parametrize("critic_head", ["mean", "weighted"])
def test_the_policy_actors_gradients_are_autograds(
    activation_fn: type[th.nn.Module], layer_norm: bool, critic_head: str
) -> None:
    # ELU has no closed form here: the autograd path is checked too.
    kwargs = dict(activation_fn=activation_fn, layer_norm=layer_norm, actor_output="policy", critic_head=critic_head)
    # Short policy steps (κ_π 3): after 150 steps π stays away from one-hot, where float32 leaves no digits to compare.
    model = SelfReflectAC(
        "BlendedPolicy", gym.make("Acrobot-v1"), seed=3, policy_kwargs=kwargs, ent_coef=0.2, policy_kappa=3.0
    )
    model.learn(150)
    policy = model.policy
    assert (policy._layers is None) == (activation_fn is th.nn.ELU)
    obs = th.as_tensor(np.random.default_rng(4).normal(size=(1, 6)), dtype=th.float32)
    params = policy.critic_parameters() + policy.actor_parameters()
    assert len(policy.critic_parameters()) == (critic_head == "weighted")
    features = policy.feature_normalizer.normalize(obs)
    for action in range(policy.n_actions):
        for entropy_coef in (0.0, -0.7):
            q, forward_pass = policy.forward_for_gradients(obs)
            values = {param: th.full_like(param, np.nan) for param in params}
            value = policy.value_gradients(q, forward_pass, action, values)
            actor = {param: th.full_like(param, np.nan) for param in policy.actor_parameters()}
            entropy = policy.policy_gradients(q, forward_pass, action, entropy_coef, actor)
            # Both gradients by one backward sweep (the algorithm's path): the two calls' numbers, to the bit.
            values_too = {param: th.full_like(param, np.nan) for param in params}
            actor_too = {param: th.full_like(param, np.nan) for param in policy.actor_parameters()}
            policy.policy_gradients(*policy.forward_for_gradients(obs), action, entropy_coef, actor_too, values_too)
            for mine, theirs in ((values, values_too), (actor, actor_too)):
                assert all(th.equal(mine[param], theirs[param]) for param in mine)
            # Autograd through the modules: V reads every preference; the policy's objective.
            preferences = policy.actor_net(features)
            want_value = policy.critic_net(preferences)[0, 0]
            log_probs = th.log_softmax(preferences, dim=1)[0]
            objective = log_probs[action] - entropy_coef * (log_probs.exp() * log_probs).sum()
            assert value == pytest.approx(want_value.item(), rel=1e-6)
            pi = log_probs.exp().detach().double().numpy()
            assert entropy == pytest.approx(-(pi * np.log(pi)).sum(), rel=1e-5)
            for param, grad in zip(params, th.autograd.grad(want_value, params, retain_graph=True)):
                np.testing.assert_allclose(values[param].numpy(), grad.numpy(), rtol=1e-5, atol=1e-7)
            want = th.autograd.grad(objective, policy.actor_parameters())
            # float32: one-hot(a) − π loses digits where π(a) is near 1, in autograd's order as in ours.
            scale = max(float(grad.abs().max()) for grad in want)
            for param, grad in zip(policy.actor_parameters(), want):
                np.testing.assert_allclose(actor[param].numpy(), grad.numpy(), rtol=1e-4, atol=1e-4 * scale)


def test_the_policy_actors_episode_matches_numpy() -> None:
    features, rewards = scripted_episode(seed=6, steps=5)
    rewards = rewards * 3
    env = ScriptedFeatureEnv(features, rewards)
    model = SelfReflectAC(
        "BlendedPolicy",
        env,
        gamma=0.9,
        trace_lambda=0.8,
        learning_rate=0.7,
        actor_learning_rate=2.0,
        kappa=2.0,
        policy_kappa=3.0,
        ent_coef=0.3,
        scale_rewards=False,
        seed=2,
        policy_kwargs=dict(
            actor_output="policy",
            net_arch=[],
            with_bias=False,
            normalize_features=False,
            actor_init_std=0.5,
            critic_init=0.8,
        ),
    )
    theta = model.policy.actor_layer().weight.detach().numpy().copy()
    steps: list[dict] = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            m = self.model
            steps.append(
                dict(
                    action=int(self.locals["action"]),
                    delta=self.locals["td_error"],
                    e_value=m.actor_trace.trace.numpy().reshape(A, K).copy(),
                    e_policy=m.policy_trace.trace.numpy().reshape(A, K).copy(),
                    theta=m.policy.actor_layer().weight.detach().numpy().copy(),
                )
            )
            return True

    model.learn(len(rewards), callback=Record())
    taken = [step["action"] for step in steps]
    expected = reference_policy_episode(
        theta, features, rewards, taken, gamma=0.9, lam=0.8, alpha=0.7, kappa=2.0,
        policy_alpha=2.0, policy_kappa=3.0, ent_coef=0.3, critic_init=0.8,
    )  # fmt: skip
    assert len(set(taken)) > 1, "the seed must draw more than one action"
    assert any(np.sign(want["delta"]) != np.sign(expected[0]["delta"]) for want in expected), "δ of both signs"
    for step, (got, want) in enumerate(zip(steps, expected, strict=True)):
        for key in ("delta", "e_value", "e_policy", "theta"):
            np.testing.assert_allclose(got[key], want[key], rtol=2e-5, atol=1e-6, err_msg=f"step {step}: {key}")
    # The episode's learning trace is the sum of both steps: rewind takes θ back to where it began.
    np.testing.assert_allclose(
        model.actor_learning_trace.numpy().reshape(A, K), expected[-1]["theta"] - theta, atol=1e-5
    )
    model.rewind()
    np.testing.assert_allclose(model.policy.actor_layer().weight.detach().numpy(), theta, atol=1e-6)


def test_the_policy_actor_draws_its_actions_from_the_softmax() -> None:
    # Step sizes of 0: the policy stays put, and the first action of every episode is a draw from π(s_0).
    features, rewards = scripted_episode(seed=1, steps=2)
    kwargs = dict(actor_output="policy", net_arch=[], normalize_features=False, actor_init_std=1.0)
    model = SelfReflectAC(
        "BlendedPolicy", ScriptedFeatureEnv(features, rewards), learning_rate=0.0, seed=0, policy_kwargs=kwargs
    )
    taken = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            taken.append(int(self.locals["action"]))
            return True

    model.learn(6000, callback=Record())
    first = taken[0::2]  # episodes of two steps
    with th.no_grad():
        probs = model.policy.probabilities(model.policy.q_values(th.as_tensor(features[:1]))).numpy()[0]
    counts = np.bincount(first, minlength=A)
    assert len(first) == 3000 and model.exploration_rate == 0.0
    # Five standard deviations of a binomial count.
    np.testing.assert_array_less(np.abs(counts - 3000 * probs), 5 * np.sqrt(3000 * probs * (1 - probs)))
    assert probs.max() - probs.min() > 0.1  # not a uniform policy, which any draw would match


def test_the_policy_actors_draw_is_numpys_choice_draw_for_draw() -> None:
    model = SelfReflectAC("BlendedPolicy", gym.make("CartPole-v1"), seed=0, policy_kwargs=dict(actor_output="policy"))
    preferences = np.random.default_rng(1).normal(scale=4.0, size=(2000, 1, 2)).astype(np.float32)
    model._rng = np.random.default_rng(7)
    reference = np.random.default_rng(7)
    draws = [model._draw(th.as_tensor(q)) for q in preferences]
    for q, draw in zip(preferences, draws):
        p = th.softmax(th.as_tensor(q), dim=1)[0].double().numpy()
        assert draw == reference.choice(2, p=p / p.sum())
    assert 0 < sum(draws) < len(draws)
    with pytest.raises(ValueError, match="probabilities are not finite"):
        model._draw(th.tensor([[np.nan, 0.0]]))


class ShiftedPolicy(BlendedPolicy):
    """A subclass that changes the action values: the policy must not differentiate its parent's."""

    def q_values(self, obs, observe: bool = False) -> th.Tensor:
        return super().q_values(obs, observe) ** 2


@pytest.mark.parametrize("case", ["unknown activation", "subclass"])
def test_networks_without_a_closed_form_are_differentiated_by_autograd(case: str) -> None:
    env = gym.make("CartPole-v1")
    if case == "subclass":
        model = SelfReflectAC(ShiftedPolicy, env, seed=0)
    else:
        model = SelfReflectAC("BlendedPolicy", env, seed=0, policy_kwargs=dict(activation_fn=th.nn.ELU))
    policy = model.policy
    assert policy._layers is None
    obs = th.as_tensor([[0.1, -0.2, 0.03, 0.4]])
    _, value, _, actor_gradient = model._act_with_gradients(obs, explore=False)
    q = policy.q_values(obs)
    action = int(q.argmax())
    want = th.autograd.grad(policy.value_from_q(q, th.tensor([action]))[0], policy.actor_parameters())
    np.testing.assert_allclose(actor_gradient.numpy(), th.cat([g.reshape(-1) for g in want]).numpy(), rtol=1e-6)
    assert value == pytest.approx(policy.value_from_q(q, th.tensor([action])).item())


def test_the_average_acts_with_its_own_weights() -> None:
    # The closed-form forward keeps its layers' tensors as fields: a deep copy (the average) must read its own.
    model = SelfReflectAC("BlendedPolicy", gym.make("CartPole-v1"), seed=0, average_share=0.5)
    model.learn(300)
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(6, 4)), dtype=th.float32)
    with th.no_grad():
        for policy in (model.policy, model.averaged_policy):
            modules = policy.actor_net(policy.feature_normalizer.normalize(obs))
            assert th.equal(policy.q_values(obs), modules)
        assert not th.equal(model.policy.q_values(obs), model.averaged_policy.q_values(obs))


@pytest.mark.parametrize(
    ("mode", "beta_rule", "truncate"),
    [
        ("accumulating", "PR", False),
        ("accumulating", "PR", True),
        ("conjugate", "PR", False),
        ("conjugate", "FR", False),
        ("conjugate", "HS", True),
        ("conjugate", "HS", False),
    ],
)
def test_episode_matches_numpy_reference(mode: str, beta_rule: str, truncate: bool) -> None:
    features, rewards = scripted_episode(seed=7)
    env = ScriptedFeatureEnv(features, rewards, truncate=truncate)
    model = make_model(env, trace_mode=mode, beta_rule=beta_rule, lambda_max=0.95)
    theta0 = model.policy.actor_layer().weight.detach().numpy().copy()
    w0 = model.policy.critic_net.weight.detach().numpy().ravel().copy()
    recorder = Recorder()
    model.learn(len(rewards), callback=recorder)
    expected = reference_episode(
        theta0,
        w0,
        features,
        rewards,
        truncate,
        gamma=0.9,
        alpha_w=0.7,
        alpha_theta=3.0,
        mode=mode,
        lam=0.8,
        beta_rule=beta_rule,
        lambda_max=0.95,
        winner=True,
    )
    assert len(recorder.steps) == len(expected) == 4
    lambdas = []
    for got, want in zip(recorder.steps, expected):
        assert got["action"] == want["action"]
        for key in ("delta", "e_w", "e_theta", "w", "theta", "lambda_critic", "lambda_actor"):
            np.testing.assert_allclose(got[key], want[key], rtol=2e-4, atol=1e-6, err_msg=key)
        lambdas.append(got["lambda_critic"])
    if mode == "conjugate":
        # The first step of an episode has no previous gradient: β = 0, so λ = 0; later ones move.
        assert lambdas[0] == 0.0
        assert any(0.0 < lam <= 0.95 for lam in lambdas[1:])


REFERENCE = dict(gamma=0.9, alpha_w=0.7, alpha_theta=3.0, lam=0.8, lambda_max=0.95)
COMPARED = ("delta", "e_w", "e_theta", "w", "theta", "learned_w", "learned_theta")


def initial_parameters(model: SelfReflectAC) -> tuple[np.ndarray, np.ndarray]:
    theta = model.policy.actor_layer().weight.detach().numpy().copy()
    return theta, model.policy.critic_net.weight.detach().numpy().ravel().copy()


def assert_steps_match(got: list[dict], want: list[dict]) -> None:
    assert len(got) == len(want)
    for step, (g, w) in enumerate(zip(got, want)):
        assert g["action"] == w["action"], step
        for key in COMPARED:
            np.testing.assert_allclose(g[key], w[key], rtol=2e-4, atol=1e-6, err_msg=f"step {step}: {key}")


@pytest.mark.parametrize("mode", ["accumulating", "conjugate"])
def test_traces_and_learning_traces_restart_from_zero_each_episode(mode: str) -> None:
    features, rewards = scripted_episode(seed=11)
    env = ScriptedFeatureEnv(features, rewards)  # every reset replays the same episode
    model = make_model(env, trace_mode=mode, lambda_max=0.95)
    theta, w = initial_parameters(model)
    recorder = Recorder()
    model.learn(2 * len(rewards), callback=recorder)
    expected = []
    for _ in range(2):  # the second episode starts from the first one's parameters, with zero traces
        episode = reference_episode(
            theta, w, features, rewards, False, **REFERENCE, mode=mode, beta_rule="PR", winner=True
        )
        expected += episode
        theta, w = episode[-1]["theta"], episode[-1]["w"]
    assert_steps_match(recorder.steps, expected)


def test_an_exploring_actor_learns_through_the_action_it_took() -> None:
    features, rewards = scripted_episode(seed=2)
    env = ScriptedFeatureEnv(features, rewards)
    model = make_model(env, exploration_initial_eps=1.0, exploration_final_eps=1.0, lambda_max=0.95, seed=4)
    theta, w = initial_parameters(model)
    recorder = Recorder()
    model.learn(len(rewards), callback=recorder)
    taken = [step["action"] for step in recorder.steps]
    greedy = reference_episode(
        theta, w, features, rewards, False, **REFERENCE, mode="conjugate", beta_rule="PR", winner=True
    )
    assert taken != [step["action"] for step in greedy], "the seed must make exploration pick another action"
    expected = reference_episode(
        theta, w, features, rewards, False, **REFERENCE, mode="conjugate", beta_rule="PR", winner=True, actions=taken
    )
    assert_steps_match(recorder.steps, expected)


def test_exploration_rate_follows_its_linear_schedule() -> None:
    features, rewards = scripted_episode(seed=1)
    model = make_model(
        ScriptedFeatureEnv(features, rewards),
        exploration_initial_eps=0.6,
        exploration_final_eps=0.1,
        exploration_fraction=0.5,
    )
    recorder = Recorder()
    total = 20
    model.learn(total, callback=recorder)
    # Step t (0-based) acts with ε = 0.6 − 0.5 · min(1, (t / total) / 0.5).
    expected = [0.6 - 0.5 * min(1.0, t / total / 0.5) for t in range(total)]
    np.testing.assert_allclose([step["exploration_rate"] for step in recorder.steps], expected, atol=1e-12)


@pytest.mark.parametrize("rule", ["PR", "FR", "HS"])
def test_beta_rules_equal_reference(rule: str) -> None:
    rng = np.random.default_rng(5)
    trace = EligibilityTrace(6, gamma=0.9, trace_lambda=0.5, mode="conjugate", beta_rule=rule, lambda_max=1.0)
    g_prev = p_prev = np.zeros(6)
    for _ in range(6):
        grad, delta = rng.normal(size=6), rng.normal()
        trace.step(th.as_tensor(grad, dtype=th.float32), delta)
        g = -2 * delta * grad
        beta = reference_beta(rule, g, g_prev, p_prev)
        assert trace.beta == pytest.approx(beta, rel=1e-4, abs=1e-6)
        lam = float(np.clip(beta / (0.9 * abs(delta)), 0.0, 1.0))
        assert trace.lambda_t == pytest.approx(lam, rel=1e-4, abs=1e-6)
        g_prev, p_prev = g, -g + beta * p_prev


def test_polak_ribiere_is_clipped_at_zero() -> None:
    # (g − g_prev)·g / ‖g_prev‖²: −0.25 for a gradient that shrank along g_prev, so PR⁺ gives 0; 2 when it grew.
    previous = th.tensor([1.0, 0.0], dtype=th.float64)
    shrank, grew = th.tensor([0.5, 0.0], dtype=th.float64), th.tensor([2.0, 0.0], dtype=th.float64)
    assert beta_polak_ribiere(shrank, previous, th.zeros(2, dtype=th.float64)) == 0.0
    assert beta_polak_ribiere(grew, previous, th.zeros(2, dtype=th.float64)) == pytest.approx(2.0)


def test_conjugate_lambda_is_bounded_on_random_data() -> None:
    rng = np.random.default_rng(0)
    trace = EligibilityTrace(10, gamma=0.95, trace_lambda=0.0, mode="conjugate", beta_rule="HS", lambda_max=0.8)
    raw, bounded = [], []
    g_prev = p_prev = np.zeros(10)
    for _ in range(300):
        grad, delta = rng.normal(size=10), rng.normal()
        trace.step(th.as_tensor(grad, dtype=th.float32), delta)
        g = -2 * delta * grad
        beta = reference_beta("HS", g, g_prev, p_prev)
        raw.append(beta / (0.95 * abs(delta)))
        bounded.append(trace.lambda_t)
        g_prev, p_prev = g, -g + beta * p_prev
    # Unbounded, the implied λ leaves [0, 1] often; bounded, it never leaves [0, λ_max].
    assert np.mean((np.array(raw) < 0) | (np.array(raw) > 1)) > 0.3
    assert min(bounded) >= 0.0 and max(bounded) <= 0.8


def test_accumulating_trace_is_geometric_sum() -> None:
    trace = EligibilityTrace(3, gamma=0.9, trace_lambda=0.5, mode="accumulating")
    grads = [np.array([1.0, 0, 0]), np.array([0, 2.0, 0]), np.array([0, 0, 4.0])]
    for grad in grads:
        out = trace.step(th.as_tensor(grad, dtype=th.float32), td_error=0.3)
    np.testing.assert_allclose(out.numpy(), [0.45**2, 2 * 0.45, 4.0], rtol=1e-6)
    trace.reset()
    assert trace.trace.abs().sum() == 0


def test_sigmoid_reference_sanity() -> None:
    assert sigmoid(np.array([0.0]))[0] == 0.5


def test_hs_beta_is_the_same_from_float32_and_float64_near_a_zero_denominator() -> None:
    # p_{t−1} almost orthogonal to g_t − g_{t−1}: the true denominator is 1e-7 of the norms it is made
    # of, ~6e-11 here (the size of real HS denominators), which float32 gradients cannot resolve.
    rng = np.random.default_rng(0)
    g_prev, p_prev, change = (rng.normal(size=50) * 1e-2 for _ in range(3))
    change -= (change @ p_prev) / (p_prev @ p_prev) * p_prev * (1 - 1e-7)
    g = g_prev + change

    def inputs(dtype: th.dtype) -> list[th.Tensor]:
        return [th.as_tensor(v, dtype=dtype).to(th.float64) for v in (g, g_prev, p_prev)]

    raw = [float((a - b).dot(a)) / float((a - b).dot(p)) for a, b, p in map(inputs, (th.float32, th.float64))]
    assert abs(raw[0] / raw[1] - 1) > 0.1 and min(map(abs, raw)) > 1e5, "unguarded, β is rounding noise"
    assert [beta_hestenes_stiefel(*inputs(d)) for d in (th.float32, th.float64)] == [0.0, 0.0]
    assert reference_beta("HS", g, g_prev, p_prev) == 0.0
    # A well-conditioned denominator is not guarded: both precisions agree with the reference.
    p_prev = change + rng.normal(size=50) * 1e-2
    betas = [beta_hestenes_stiefel(*inputs(d)) for d in (th.float32, th.float64)]
    assert betas[0] == pytest.approx(betas[1], rel=1e-5)
    assert betas[1] == pytest.approx(reference_beta("HS", g, g_prev, p_prev), rel=1e-9)


def test_conjugate_lambda_divides_by_the_size_of_a_negative_td_error() -> None:
    grads = [np.array([1.0, 0.5]), np.array([0.8, 0.9])]
    trace = EligibilityTrace(2, 0.9, 0.0, "conjugate", "FR", 1.0)
    trace.step(th.as_tensor(grads[0], dtype=th.float32), 0.5)
    trace.step(th.as_tensor(grads[1], dtype=th.float32), -0.4)
    g0, g1 = -2 * 0.5 * grads[0], -2 * -0.4 * grads[1]
    expected = min(1.0, (g1 @ g1) / (g0 @ g0) / (0.9 * 0.4))
    assert expected > 0.0 and trace.lambda_t == pytest.approx(expected, rel=1e-6)


def overshoot_shifts(scale: float, kappa: float | None) -> list[tuple[float, float]]:
    """
    (|ΔV(s_t)|, |δ_t|) of each update on features ×``scale``, with the default head and linear units
    on the features (sigmoid units would saturate): V = w Q(a) is linear in θ, so the bound is exact.
    """
    features, rewards = scripted_episode(seed=4, steps=4)
    env = ScriptedFeatureEnv(features * scale, rewards)
    env.observation_space = gym.spaces.Box(0.0, scale, (K,), np.float32)
    model = SelfReflectAC(
        "BlendedPolicy", env, learning_rate=1.0, kappa=kappa, scale_rewards=False, seed=3,
        exploration_initial_eps=0.0, exploration_final_eps=0.0,
        policy_kwargs=dict(net_arch=[], with_bias=False, normalize_features=False),
    )  # fmt: skip
    shifts = []

    class Shift(BaseCallback):
        def _on_step(self) -> bool:
            obs = th.as_tensor(self.locals["obs_tensor"])
            with th.no_grad():
                after = float(self.model.policy.predict_values(obs).item())
            shifts.append((abs(after - self.locals["value"]), abs(self.locals["td_error"])))
            return True

    model.learn(len(rewards), callback=Shift())
    return shifts


@pytest.mark.parametrize("scale", [1.0, 1000.0])
def test_the_overshoot_bound_keeps_the_step_on_v_below_the_td_error(scale: float) -> None:
    # Unbounded, the same updates move V(s_t) by more than |δ_t|, or diverge (the premise, checked here).
    unbounded = [shift / delta for shift, delta in overshoot_shifts(scale, kappa=None) if delta > 1e-6]
    assert not np.isfinite(unbounded).all() or max(unbounded) > 1.5
    bounded = overshoot_shifts(scale, kappa=2.0)
    assert np.isfinite(bounded).all()
    for shift, delta in bounded:
        assert shift <= delta / 2.0 + 1e-6, (shift, delta)  # at most |δ|/κ: never an overshoot


@pytest.mark.parametrize("min_scale, size", [(0.0, 5.0), (1.0, 5.0), (1.0, 0.05)])
def test_reward_scaler_and_feature_statistics_match_numpy(min_scale: float, size: float) -> None:
    # min_scale 0 is streaming deep RL's scaling; 1 (the default) only ever scales down: small
    # rewards (size 0.05, a spread of the return far below 1) are learned as they are.
    rng = np.random.default_rng(1)
    rewards, ends = rng.normal(size=40) * size, set(range(9, 40, 10))
    scaler = RewardScaler(gamma=0.9, min_scale=min_scale)
    traces, scaled, u = [], [], 0.0
    for t, reward in enumerate(rewards):
        u = 0.9 * u + reward
        traces.append(u)
        scaled.append(scaler.scale(float(reward)))
        spread = np.sqrt((np.var(traces, ddof=1) if len(traces) > 1 else 1.0) + 1e-8)
        expected = reward / max(spread, min_scale)
        assert scaled[-1] == pytest.approx(expected, rel=1e-9)
        if t in ends:
            scaler.reset()
            u = 0.0
    samples = rng.normal(size=(30, 4)) * [1, 10, 100, 0.1] + [0, 5, -3, 1]
    stats = RunningMeanVar((4,))
    for sample in samples:
        stats.update(th.as_tensor(sample))
    np.testing.assert_allclose(stats.mean.numpy(), samples.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats.var.numpy(), samples.var(axis=0, ddof=1), rtol=1e-10)


def test_unit_head_reads_the_taken_unit_with_a_fixed_weight() -> None:
    env = ScriptedFeatureEnv(*scripted_episode(seed=9))
    kwargs = dict(critic_head="unit", critic_activation="linear", critic_init=0.8, actor_init_std=0.8)
    model = make_model(env, policy_kwargs=kwargs)
    policy = model.policy
    assert policy.critic_parameters() == [] and not policy.critic_net.weight.requires_grad
    obs = th.as_tensor(env.features[:4])
    q = policy.q_values(obs).detach().numpy()
    winners = np.argmax(q, axis=1)
    np.testing.assert_array_equal(policy.winners(policy.q_values(obs)).numpy(), winners)
    np.testing.assert_allclose(policy.predict_values(obs).detach().numpy(), 0.8 * q[np.arange(4), winners], rtol=1e-6)
    taken = th.tensor([0, 1, 2, 0])
    np.testing.assert_allclose(
        policy.value_from_q(policy.q_values(obs), taken).detach().numpy(), 0.8 * q[np.arange(4), taken], rtol=1e-6
    )
    # Through the algorithm: ∂V/∂θ_a = w Q_a (1 − Q_a) F on the taken row only; nothing for the critic.
    model.exploration_rate = 0.0
    action, value, grad_w, grad_theta = model._act_with_gradients(obs[:1], explore=False)
    qa = q[0, action]
    assert action == int(np.argmax(q[0])) and value == pytest.approx(0.8 * qa, rel=1e-6)
    assert grad_w.numel() == 0
    expected_theta = np.zeros((A, K))
    expected_theta[action] = 0.8 * qa * (1 - qa) * env.features[0]
    np.testing.assert_allclose(grad_theta.numpy().reshape(A, K), expected_theta, rtol=1e-5, atol=1e-8)


def test_the_default_configuration_is_watkins_q_lambda_and_matches_numpy() -> None:
    # The constructor's defaults, with one linear layer in place of the hidden ones, so that numpy can
    # write the step out: accumulating traces cut on exploration, the l2 bound, rewards scaled down
    # by the spread of the return (rewards ×20 so that it is above 1 and the scaling acts), unit head.
    features, rewards = scripted_episode(seed=5, steps=5)
    rewards = rewards * 20
    env = ScriptedFeatureEnv(features, rewards)
    model = SelfReflectAC(
        "BlendedPolicy",
        env,
        gamma=0.9,
        learning_rate=0.8,
        exploration_initial_eps=0.5,
        exploration_final_eps=0.5,
        seed=1,
        policy_kwargs=dict(net_arch=[], with_bias=False, normalize_features=False, actor_init_std=0.5),
    )
    assert model.policy.critic_parameters() == []  # the unit head's weight is fixed, no bias
    theta = model.policy.actor_layer().weight.detach().numpy().copy()
    recorder = Recorder()
    model.learn(len(rewards), callback=recorder)
    taken = [step["action"] for step in recorder.steps]
    assert (model.kappa, model.scale_rewards) == (2.0, True)
    expected = reference_q_lambda_episode(
        theta, features, rewards, taken, gamma=0.9, alpha=0.8, lam=0.8, kappa=2.0, min_reward_scale=1.0
    )
    learned = [want["reward"] for want in expected]
    assert any(r != raw for r, raw in zip(learned, rewards)) and learned[0] == pytest.approx(rewards[0]), (
        "scaling must act"
    )
    greedy = [int(np.argmax(step["theta"] @ f)) for step, f in zip([dict(theta=theta), *expected[:-1]], features)]
    cuts = [a != g for a, g in zip(taken, greedy)]
    assert any(cuts) and not all(cuts), "the seed must explore on some steps and not on others"
    for step, (got, want) in enumerate(zip(recorder.steps, expected, strict=True)):
        assert got["action"] == want["action"], step
        for key in ("delta", "e_theta", "theta"):
            np.testing.assert_allclose(got[key], want[key], rtol=2e-4, atol=1e-6, err_msg=f"step {step}: {key}")
