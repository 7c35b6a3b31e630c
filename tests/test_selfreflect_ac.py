"""SelfReflectAC as an SB3 algorithm: runs, callbacks, logging, save/load, bad input."""

import csv
import inspect
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import ScriptedFeatureEnv
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback, StopTrainingOnMaxEpisodes
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import ActorCriticPolicy

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import BlendedPolicy, SelfReflectAC, SelfReflectionCallback, paper_hyperparameters

GRID = dict(step_reward=0.07)


def grid(**kwargs) -> gym.Env:
    return gym.make("GridHoming-v0", **{**GRID, **kwargs})


def parameters(model: SelfReflectAC) -> np.ndarray:
    return th.cat([p.detach().reshape(-1) for p in model.policy.parameters()]).numpy().copy()


def policy_state(policy: BlendedPolicy) -> np.ndarray:
    """The weights and the feature statistics, as one float64 vector."""
    return th.cat([v.detach().reshape(-1).double() for v in policy.state_dict().values()]).numpy().copy()


def test_non_default_kwargs_and_hidden_layers_run_and_parse_their_schedules() -> None:
    model = SelfReflectAC(
        "BlendedPolicy",
        grid(),
        learning_rate="lin_0.4",
        actor_learning_rate=lambda progress: 10.0 * progress,
        gamma=0.8,
        trace_mode="accumulating",
        trace_lambda=0.5,
        rho=0.95,
        exploration_initial_eps=0.5,
        policy_kwargs=dict(net_arch=[8], with_bias=True, critic_activation="linear"),
        seed=1,
    )
    before = parameters(model)
    model.learn(300)
    assert model.num_timesteps == 300
    assert not np.allclose(parameters(model), before)
    assert model.lr_schedule(0.5) == pytest.approx(0.2)
    assert model.actor_lr_schedule(0.25) == pytest.approx(2.5)
    assert len(model.policy.actor_parameters()) == 4  # hidden weight and bias, actor weight and bias
    assert all(np.isfinite(parameters(model)))


def test_predict_is_greedy_when_deterministic_and_explores_otherwise() -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0, exploration_initial_eps=1.0)
    obs, _ = grid().reset()
    winner = int(model.policy.q_values(th.as_tensor(obs)[None]).argmax())
    assert all(int(model.predict(obs, deterministic=True)[0]) == winner for _ in range(20))
    model.exploration_rate = 1.0
    actions = {int(model.predict(obs)[0]) for _ in range(60)}
    assert actions == {0, 1, 2}
    batch, _ = model.predict(np.stack([obs, obs]), deterministic=True)
    assert batch.shape == (2,) and (batch == winner).all()


def test_progress_bar_eval_checkpoint_and_max_episodes(tmp_path) -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0)
    eval_cb = EvalCallback(Monitor(grid()), eval_freq=200, n_eval_episodes=2, log_path=str(tmp_path / "eval"))
    checkpoint = CheckpointCallback(save_freq=250, save_path=str(tmp_path / "ckpt"), name_prefix="sr")
    stop = StopTrainingOnMaxEpisodes(max_episodes=7)
    model.learn(100_000, callback=[eval_cb, checkpoint, stop, SelfReflectionCallback()], progress_bar=True)
    assert len(model.episode_history) == 7
    assert model.num_timesteps == sum(e.length for e in model.episode_history) < 100_000
    assert eval_cb.n_calls == model.num_timesteps and len(eval_cb.evaluations_timesteps) >= 1
    saved = sorted(p.name for p in (tmp_path / "ckpt").iterdir())
    assert saved[0] == "sr_250_steps.zip" and len(saved) == model.num_timesteps // 250
    assert (tmp_path / "eval" / "evaluations.npz").exists()


def test_logs_the_training_quantities(tmp_path) -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0, trace_mode="conjugate")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(1500, log_interval=1, callback=SelfReflectionCallback())
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == len(model.episode_history)
    for key in (
        "train/td_error",
        "train/lambda_critic",
        "train/lambda_actor",
        "train/beta_critic",
        "train/beta_actor",
        "train/critic_trace_norm",
        "train/actor_param_norm",
        "reflection/reflected",
        "reflection/rewound",
        "rollout/ep_len_mean",
        "rollout/success_rate",
        "rollout/exploration_rate",
    ):
        assert key in rows[0], key
    lambdas = [float(r["train/lambda_critic"]) for r in rows]
    assert all(0.0 <= lam <= model.lambda_max for lam in lambdas)
    assert int(rows[-1]["reflection/reflected"]) == model.n_reflected
    assert int(rows[-1]["reflection/rewound"]) == model.n_rewound
    assert float(rows[-1]["rollout/ep_len_mean"]) == pytest.approx(
        np.mean([e.length for e in model.episode_history]), rel=1e-6
    )


def test_a_policy_actor_logs_its_entropy(tmp_path) -> None:
    kwargs = dict(policy_kwargs=dict(actor_output="policy"), policy_kappa=3.0)  # short steps: H moves slowly
    model = SelfReflectAC("BlendedPolicy", gym.make("CartPole-v1"), seed=0, **kwargs)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(600, log_interval=1)
    with open(tmp_path / "progress.csv") as file:
        entropies = [float(row["train/entropy"]) for row in csv.DictReader(file)]
    # A mean over each logged window of H(π(s_t)) = −Σ π log π, in (0, ln 2] for two actions;
    # the small initial weights start it near ln 2.
    assert len(entropies) == len(model.episode_history) and all(0.0 < h <= np.log(2) for h in entropies)
    assert entropies[0] > 0.99 * np.log(2)


def test_tensorboard_log_and_run_name(tmp_path) -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0, tensorboard_log=str(tmp_path))
    model.learn(400, tb_log_name="homing", log_interval=1)
    runs = [p.name for p in tmp_path.iterdir()]
    assert runs == ["homing_1"]
    assert any(f.name.startswith("events.out.tfevents") for f in (tmp_path / "homing_1").iterdir())


def test_terminated_does_not_bootstrap_but_truncated_does() -> None:
    features = np.array([[1.0, 0.0], [0.0, 1.0]])
    for truncate in (False, True):
        env = ScriptedFeatureEnv(features, np.array([0.25]), truncate=truncate)
        # Fixed features (no running normalisation), so that V(s') can be read before learning.
        kwargs = dict(exploration_initial_eps=0.0, policy_kwargs=dict(normalize_features=False))
        model = SelfReflectAC("BlendedPolicy", env, seed=0, **kwargs)
        v_next = model.policy.predict_values(th.as_tensor(features[1:], dtype=th.float32)).item()
        v_now = model.policy.predict_values(th.as_tensor(features[:1], dtype=th.float32)).item()
        deltas: list[float] = []
        model.learn(1, callback=lambda locals_, globals_, out=deltas: out.append(locals_["td_error"]) or True)
        expected = 0.25 + (model.gamma * v_next if truncate else 0.0) - v_now
        assert deltas[0] == pytest.approx(expected, abs=1e-6)


def test_success_comes_from_is_success_when_present() -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0)
    model.learning_enabled = False
    model.learn(250)
    assert [e.success for e in model.episode_history] == [False, False]
    assert all(e.truncated and e.length == 100 for e in model.episode_history)
    scripted = SelfReflectAC("BlendedPolicy", ScriptedFeatureEnv(np.ones((3, 2)), np.zeros(2)), seed=0)
    scripted.learn(2)
    assert scripted.episode_history[0].success  # no is_success: terminated means success


def test_learning_disabled_changes_nothing_and_acts_greedily() -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0, exploration_initial_eps=1.0)
    model.learning_enabled = False
    before = parameters(model)
    model.learn(200)
    np.testing.assert_array_equal(parameters(model), before)
    lengths = [e.length for e in model.episode_history]
    greedy = evaluate_policy(model, grid(), n_eval_episodes=2, return_episode_rewards=True, warn=False)[1]
    assert lengths == list(greedy)


def test_save_load_predicts_and_continues_identically(tmp_path) -> None:
    kwargs = dict(seed=4, trace_mode="conjugate", beta_rule="HS", exploration_initial_eps=0.3)
    model = SelfReflectAC("BlendedPolicy", grid(slip_prob=0.2), **kwargs)
    model.learn(1234, callback=SelfReflectionCallback())
    model.save(tmp_path / "model.zip")
    loaded = SelfReflectAC.load(tmp_path / "model.zip")  # no env
    obs = np.stack([grid().reset()[0] for _ in range(1)] + [np.eye(100, dtype=np.float32)[7]])
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    np.testing.assert_array_equal(parameters(model), parameters(loaded))
    for name in ("critic_learning_trace", "actor_learning_trace"):
        np.testing.assert_array_equal(getattr(model, name).numpy(), getattr(loaded, name).numpy())
    for trace in ("critic_trace", "actor_trace"):
        for tensor in ("trace", "prev_gradient", "prev_direction"):
            np.testing.assert_array_equal(
                getattr(getattr(model, trace), tensor).numpy(), getattr(getattr(loaded, trace), tensor).numpy()
            )
    np.testing.assert_array_equal(policy_state(model.averaged_policy), policy_state(loaded.averaged_policy))
    assert loaded.n_averaged == model.n_averaged == 1234
    assert loaded.episode_history == model.episode_history
    assert loaded.exploration_rate == model.exploration_rate
    assert loaded._total_timesteps == model._total_timesteps and loaded.num_timesteps == model.num_timesteps

    # Continue both on identical fresh worlds: same episodes, same parameters.
    def env():
        e = grid(slip_prob=0.2)
        e.reset(seed=99)
        return e

    model.set_env(env())
    loaded.set_env(env())
    for each in (model, loaded):  # set_env resets the world: the episode under way is dropped, and said so
        with pytest.warns(UserWarning, match="middle of an episode"):
            each.learn(700, reset_num_timesteps=False, callback=SelfReflectionCallback())
    assert [e.length for e in loaded.episode_history] == [e.length for e in model.episode_history]
    np.testing.assert_array_equal(parameters(model), parameters(loaded))
    np.testing.assert_array_equal(policy_state(model.averaged_policy), policy_state(loaded.averaged_policy))


def test_a_policy_actor_saves_loads_and_continues_identically(tmp_path) -> None:
    kwargs = dict(seed=4, policy_kwargs=dict(actor_output="policy"), ent_coef=0.05)
    model = SelfReflectAC("BlendedPolicy", gym.make("CartPole-v1"), **kwargs)
    model.learn(1234, callback=SelfReflectionCallback())
    assert model.n_reflected + model.n_rewound > 0 and model.policy_trace.trace.abs().sum() > 0
    model.save(tmp_path / "model.zip")
    loaded = SelfReflectAC.load(tmp_path / "model.zip")
    assert loaded.policy_actor and loaded.policy.critic_head == "mean" and loaded.ent_coef == 0.05
    np.testing.assert_array_equal(parameters(model), parameters(loaded))
    np.testing.assert_array_equal(model.policy_trace.trace.numpy(), loaded.policy_trace.trace.numpy())
    np.testing.assert_array_equal(model.actor_learning_trace.numpy(), loaded.actor_learning_trace.numpy())
    np.testing.assert_array_equal(policy_state(model.averaged_policy), policy_state(loaded.averaged_policy))

    def env():
        e = gym.make("CartPole-v1")
        e.reset(seed=99)
        return e

    model.set_env(env())
    loaded.set_env(env())
    for each in (model, loaded):
        with pytest.warns(UserWarning, match="middle of an episode"):
            each.learn(700, reset_num_timesteps=False, callback=SelfReflectionCallback())
    assert [e.length for e in loaded.episode_history] == [e.length for e in model.episode_history]
    np.testing.assert_array_equal(parameters(model), parameters(loaded))


def test_a_policy_actor_acts_by_its_mode_or_a_draw_and_refuses_replay() -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0, policy_kwargs=dict(actor_output="policy"))
    with th.no_grad():
        model.averaged_policy.actor_layer().bias.copy_(th.tensor([0.0, 1.0, 0.5]))
    obs = np.eye(100, dtype=np.float32)[:1].repeat(4000, axis=0)
    greedy = model.predict(obs, deterministic=True)[0]
    assert (greedy == 1).all() and model.exploration_rate == 0.0
    drawn = np.bincount(model.predict(obs, deterministic=False)[0], minlength=3) / len(obs)
    with th.no_grad():
        probs = model.averaged_policy.probabilities(model.averaged_policy.q_values(th.as_tensor(obs[:1])))[0].numpy()
    np.testing.assert_allclose(drawn, probs, atol=0.03)
    model.learn(300, callback=SelfReflectionCallback())
    model.record_chain = True
    model._decision_pending = True
    with pytest.raises(ValueError, match="by replay with a policy actor"):
        model.reflect(replay_sweeps=1)


def test_predict_acts_with_the_polynomial_decay_average_of_the_learning_policy() -> None:
    share = 0.25
    model = SelfReflectAC("BlendedPolicy", grid(slip_prob=0.2), seed=1, average_share=share)
    learning = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            learning.append(policy_state(self.model.policy))
            return True

    model.learn(400, callback=Record())
    # A_n = A_{n-1} + (w_n - A_{n-1}) (1 + η) / (n + η), 1 + η = 1 / share: the first update replaces A.
    average = np.zeros_like(learning[0])
    for n, state in enumerate(learning, start=1):
        average += (state - average) * (1 / share) / (n + 1 / share - 1)
    assert model.n_averaged == 400
    np.testing.assert_allclose(policy_state(model.averaged_policy), average, rtol=1e-5, atol=1e-6)
    assert np.abs(average - learning[-1]).max() > 1e-3  # the average is not the learner
    # predict and the cool-down act with the average, and the cool-down leaves it alone.
    with th.no_grad():
        model.averaged_policy.actor_net[-1].bias[2] += 1e3
    observations = np.eye(100, dtype=np.float32)
    assert (model.predict(observations, deterministic=True)[0] == 2).all()
    assert (model.policy.predict(observations, deterministic=True)[0] != 2).any()
    taken = []

    class Actions(BaseCallback):
        def _on_step(self) -> bool:
            taken.append(int(self.locals["action"]))
            return True

    cooled = policy_state(model.averaged_policy)
    model.learning_enabled = False
    model.learn(50, reset_num_timesteps=False, callback=Actions())
    assert taken == [2] * 50 and model.n_averaged == 400
    np.testing.assert_array_equal(policy_state(model.averaged_policy), cooled)
    paper = SelfReflectAC("BlendedPolicy", grid(), **paper_hyperparameters())
    assert paper.averaged_policy is None and paper.acting_policy is paper.policy


def test_the_learning_switches_are_saved_attributes_not_hyperparameters(tmp_path) -> None:
    # SB3's DQN has 26 constructor parameters; the policy actor's bound and entropy weight make 28, and
    # no more: the switches between learn() calls are state.
    assert len(inspect.signature(SelfReflectAC.__init__).parameters) - 1 <= 28
    with pytest.raises(TypeError, match="learning_enabled"):
        SelfReflectAC("BlendedPolicy", grid(), learning_enabled=False)
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0)
    assert model.learning_enabled and not model.cooldown_learning_traces
    model.learning_enabled, model.cooldown_learning_traces = False, True
    model.save(tmp_path / "cooling.zip")
    loaded = SelfReflectAC.load(tmp_path / "cooling.zip", env=grid())
    assert not loaded.learning_enabled and loaded.cooldown_learning_traces


def test_a_model_saved_without_an_average_starts_it_from_its_policy(tmp_path) -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0, average_share=None)
    model.learn(300)
    model.save(tmp_path / "plain.zip")
    loaded = SelfReflectAC.load(tmp_path / "plain.zip", average_share=0.05)
    np.testing.assert_array_equal(policy_state(loaded.averaged_policy), policy_state(model.policy))
    observations = np.eye(100, dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(observations, True)[0], model.predict(observations, True)[0])
    assert SelfReflectAC.load(tmp_path / "plain.zip").average_share is None  # as saved


def test_a_model_saved_with_an_average_loads_without_one(tmp_path) -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0)
    model.learn(300)
    model.save(tmp_path / "averaged.zip")
    loaded = SelfReflectAC.load(tmp_path / "averaged.zip", average_share=None)
    assert loaded.averaged_policy is None and loaded.acting_policy is loaded.policy
    np.testing.assert_array_equal(parameters(loaded), parameters(model))
    # set_parameters from a file leaves out, or starts, the average as load does.
    plain = SelfReflectAC("BlendedPolicy", grid(), seed=1, average_share=None)
    plain.set_parameters(str(tmp_path / "averaged.zip"))
    np.testing.assert_array_equal(parameters(plain), parameters(model))
    averaged = SelfReflectAC("BlendedPolicy", grid(), seed=1)
    plain.save(tmp_path / "plain.zip")
    averaged.set_parameters(str(tmp_path / "plain.zip"))
    np.testing.assert_array_equal(policy_state(averaged.averaged_policy), policy_state(plain.policy))


def test_load_with_overrides_rebuilds_the_schedules(tmp_path) -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0)
    model.save(tmp_path / "m")
    loaded = SelfReflectAC.load(tmp_path / "m", env=grid(), learning_rate=0.25, trace_mode="accumulating")
    assert loaded.learning_rate == 0.25 and loaded.lr_schedule(1.0) == 0.25
    assert loaded.critic_trace.mode == "accumulating"
    loaded.learn(50)
    with pytest.raises(ValueError, match="gamma"):
        SelfReflectAC.load(tmp_path / "m", gamma=1.5)


def test_same_seed_same_run() -> None:
    runs = []
    for _ in range(2):
        model = SelfReflectAC("BlendedPolicy", grid(slip_prob=0.3), seed=11, exploration_initial_eps=0.5)
        model.learn(800, callback=SelfReflectionCallback())
        runs.append(([e.length for e in model.episode_history], parameters(model)))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


class NaNRewardEnv(ScriptedFeatureEnv):
    def step(self, action: int):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, float("nan") if self.t == 2 else reward, terminated, truncated, info


class NaNObservationEnv(ScriptedFeatureEnv):
    def step(self, action: int):
        obs, reward, terminated, truncated, info = super().step(action)
        obs[0] = np.inf if self.t == 3 else obs[0]
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize(
    ("env_class", "message"), [(NaNRewardEnv, "reward nan at step 2"), (NaNObservationEnv, "observation at step 3")]
)
def test_non_finite_input_names_the_step(env_class, message: str) -> None:
    env = env_class(np.full((6, 3), 0.5), np.zeros(5))
    model = SelfReflectAC("BlendedPolicy", env, seed=0)
    with pytest.raises(ValueError, match=message):
        model.learn(5)


def test_layer_norm_standardises_each_hidden_layer_before_its_activation(tmp_path) -> None:
    kwargs = dict(net_arch=[16, 8], layer_norm=True)
    model = SelfReflectAC("BlendedPolicy", gym.make("CartPole-v1"), seed=0, policy_kwargs=kwargs)
    hidden = [m for m in model.policy.actor_net if isinstance(m, th.nn.Linear)][:-1]
    kinds = [type(m).__name__ for m in model.policy.actor_net]
    assert kinds == ["Linear", "LayerNorm", "Tanh", "Linear", "LayerNorm", "Tanh", "Linear"]
    norms = [m for m in model.policy.actor_net if isinstance(m, th.nn.LayerNorm)]
    assert [n.normalized_shape for n in norms] == [(16,), (8,)]
    seen: dict[str, list[np.ndarray]] = {"linear": [], "norm": []}
    for name, modules in (("linear", hidden), ("norm", norms)):
        for module in modules:
            module.register_forward_hook(lambda m, args, out, name=name: seen[name].append(out.detach().numpy()))
    model.policy.q_values(th.as_tensor(np.random.default_rng(0).normal(size=(5, 4)), dtype=th.float32))
    for linear, norm in zip(seen["linear"], seen["norm"]):  # what each hidden activation receives
        centred = linear - linear.mean(axis=1, keepdims=True)
        expected = centred / np.sqrt(linear.var(axis=1, keepdims=True) + 1e-5)  # torch's default eps
        np.testing.assert_allclose(norm, expected, rtol=1e-4, atol=1e-5)
    model.learn(300)
    model.save(tmp_path / "model.zip")
    loaded = SelfReflectAC.load(tmp_path / "model.zip")
    assert loaded.policy.layer_norm
    np.testing.assert_array_equal(parameters(model), parameters(loaded))


def test_bad_spaces_and_settings_are_named() -> None:
    with pytest.raises(ValueError, match=r"Discrete action space.*Box"):
        SelfReflectAC("BlendedPolicy", gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="Discrete action space"):
        BlendedPolicy(spaces.Box(0, 1, (3,)), spaces.MultiDiscrete([2, 2]))
    with pytest.raises(ValueError, match="n_envs=2"):
        SelfReflectAC("BlendedPolicy", make_vec_env("GridHoming-v0", n_envs=2))
    for kwargs, message in (
        (dict(trace_mode="replacing"), "trace_mode='replacing'"),
        (dict(beta_rule="DY"), "beta_rule='DY'"),
        (dict(gamma=1.2), "gamma=1.2"),
        (dict(trace_lambda=-0.1), "trace_lambda=-0.1"),
        (dict(lambda_max=1.5), "lambda_max=1.5"),
        (dict(kappa=0.0), "kappa=0.0"),
        (dict(average_share=0.0), "average_share=0.0"),
        (dict(average_share=1.5), "average_share=1.5"),
        (dict(average_share=True), "average_share=True"),
        (dict(learning_rate=float("inf")), "learning_rate=inf: a step size must be a finite number"),
        (dict(learning_rate="lin_-1"), "learning_rate='lin_-1': a step size must be a finite number >= 0"),
        (dict(actor_learning_rate="lin_inf"), "actor_learning_rate='lin_inf'"),
        (dict(policy_kwargs=dict(layer_norm="no")), "layer_norm='no' must be True or False"),
        (dict(policy_kwargs=dict(with_bias=1)), "with_bias=1 must be True or False"),
        (dict(rho=0.0), "rho=0.0"),
        (dict(exploration_final_eps=-1.0), "exploration_final_eps"),
        (dict(learning_rate=-0.1), "learning_rate=-0.1"),
        (dict(actor_learning_rate="exp_0.1"), "actor_learning_rate='exp_0.1'"),
        (dict(policy_kwargs=dict(critic_activation="tanh")), "critic_activation='tanh'"),
        (dict(policy_kwargs=dict(net_arch=[0])), "net_arch"),
        (dict(policy_kwargs=dict(actor_output="q")), "actor_output='q' is unknown"),
        (dict(policy_kwargs=dict(actor_output="policy", critic_head="unit")), "critic_head='unit' does not go"),
        (dict(policy_kwargs=dict(critic_head="mean")), "critic_head='mean' does not go with actor_output='values'"),
        (dict(policy_kappa=-1.0), "policy_kappa=-1.0"),
        (dict(ent_coef=-0.01), "ent_coef=-0.01"),
    ):
        with pytest.raises(ValueError, match=message):
            SelfReflectAC("BlendedPolicy", grid(), **kwargs)
    with pytest.raises(ValueError, match="Policy MlpPolicy unknown"):
        SelfReflectAC("MlpPolicy", grid())
    with pytest.raises(TypeError, match="needs a BlendedPolicy"):
        SelfReflectAC(ActorCriticPolicy, grid())


def test_stochastic_predict_never_touches_the_training_random_stream() -> None:
    runs = []
    for evaluate in (False, True):
        model = SelfReflectAC("BlendedPolicy", grid(), seed=3, exploration_initial_eps=0.5)
        model.learn(200)
        if evaluate:  # what an EvalCallback with deterministic=False would do between two learn() calls
            obs, _ = grid().reset()
            for _ in range(50):
                model.predict(obs, deterministic=False)
        model.learn(300, reset_num_timesteps=False)
        runs.append(parameters(model))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_exploration_by_episodes_reaches_its_final_value_within_the_run() -> None:
    model = SelfReflectAC(
        "BlendedPolicy",
        grid(),
        seed=0,
        exploration_initial_eps=0.5,
        exploration_final_eps=0.05,
        exploration_episodes=8,
    )
    seen: list[tuple[int, float]] = []

    class Watch(BaseCallback):
        def _on_step(self) -> bool:
            seen.append((self.model._episode_num - int(self.locals["done"]), self.model.exploration_rate))
            return True

    model.learn(12 * 100, callback=[Watch(), StopTrainingOnMaxEpisodes(12)])
    assert len(model.episode_history) == 12
    for episode, eps in seen:
        assert eps == pytest.approx(0.5 - 0.45 * min(1.0, episode / 8))
    assert seen[-1][1] == pytest.approx(0.05) and seen[0][1] == pytest.approx(0.5)


def test_a_mid_episode_reset_warns_that_the_learning_traces_are_dropped(tmp_path) -> None:
    model = SelfReflectAC("BlendedPolicy", grid(), seed=0)
    model.learn(3)  # three steps into the first episode
    model.save(tmp_path / "mid")
    loaded = SelfReflectAC.load(tmp_path / "mid", env=grid())
    with pytest.warns(UserWarning, match="middle of an episode \\(3 steps"):
        loaded.learn(5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.learn(100, reset_num_timesteps=False)  # the same env goes on: nothing is dropped


def test_save_load_keeps_the_reward_scale_and_feature_statistics(tmp_path) -> None:
    kwargs = dict(scale_rewards=True, kappa=2.0, policy_kwargs=dict(normalize_features=True))
    model = SelfReflectAC("BlendedPolicy", grid(step_reward=-0.1), seed=5, **kwargs)
    model.learn(400)
    assert model.reward_scaler.count == 400 and model.policy.feature_normalizer.count == 400
    model.save(tmp_path / "scaled")
    loaded = SelfReflectAC.load(tmp_path / "scaled")
    for name in ("trace", "count", "mean", "m2"):
        assert getattr(model.reward_scaler, name) == getattr(loaded.reward_scaler, name), name
    assert th.equal(model.policy.feature_normalizer.m2, loaded.policy.feature_normalizer.m2)
    obs = np.eye(100, dtype=np.float32)[[7, 20, 95]]
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
