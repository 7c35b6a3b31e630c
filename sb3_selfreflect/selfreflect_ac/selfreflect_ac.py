"""SelfReflectAC: the self-reflective blended actor-critic, trained online with two eligibility traces."""

import copy
import io
import pathlib
import pickle
import sys
import time
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar, Literal, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import LinearSchedule, safe_mean
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from sb3_selfreflect.common.episodes import EpisodeRecord, episode_success
from sb3_selfreflect.common.normalization import RewardScaler
from sb3_selfreflect.common.schedules import as_schedule
from sb3_selfreflect.selfreflect_ac.native import PolicyStep, compiled_step
from sb3_selfreflect.selfreflect_ac.policies import BlendedPolicy, ForwardPass
from sb3_selfreflect.selfreflect_ac.traces import BetaRule, EligibilityTrace, TraceMode

SelfSelfReflectAC = TypeVar("SelfSelfReflectAC", bound="SelfReflectAC")


# What a replayed reflection learns towards (SelfReflectAC.reflect).
REPLAY_TARGETS: tuple[str, ...] = ("td", "return")


class Transition(NamedTuple):
    """
    One step of an episode's chain, as it was learned online.

    :param obs: s_t as the policy reads it
    :param action: a_t
    :param reward: the reward learned from (scaled, with ``scale_rewards``)
    :param next_obs: s_{t+1}, or None when the episode terminated there
    :param bumped: the world said the step collided (``info["collided"]``)
    """

    obs: th.Tensor
    action: int
    reward: float
    next_obs: th.Tensor | None
    bumped: bool


def _flat(tensors: Sequence[th.Tensor]) -> th.Tensor:
    # A group may be empty: the "unit" critic head without a bias has no learned parameter.
    return th.cat([t.reshape(-1) for t in tensors]) if tensors else th.zeros(0)


def _views(flat: th.Tensor, params: Sequence[nn.Parameter]) -> list[th.Tensor]:
    """Views of ``flat``, one shaped as each parameter, in order."""
    return [piece.view_as(param) for param, piece in zip(params, flat.split([param.numel() for param in params]))]


def _share_one_tensor(params: list[nn.Parameter]) -> th.Tensor:
    """
    Make the parameters views of one flat tensor, and return it: a step on the whole group is then one
    ``add_`` (a loop over the parameters cost ~5 % of a learning step). SB3 loads parameters in place
    (``load_state_dict`` copies), which keeps the views.
    """
    flat = _flat([param.data for param in params])
    for param, view in zip(params, _views(flat, params)):
        param.data = view
    return flat


class SelfReflectAC(BaseAlgorithm):
    """
    Self-reflective blended actor-critic (Altahhan, "Self-reflective Deep Reinforcement Learning").

    After every environment step the TD error δ_t = r + γ V(s') (1 − terminated) − V(s) drives two
    eligibility traces, one for the critic's weights w and one for the actor's θ, and the updates
    Δw = α_w δ e_w, Δθ = α_θ δ e_θ are applied at once: TD(λ), with no optimiser. The updates of an
    episode add up to its learning traces L_w, L_θ, which :meth:`reflect` re-applies and
    :meth:`rewind` undoes between episodes (eq. 17, 18); :class:`SelfReflectionCallback` decides which.

    The defaults are Watkins's Q(λ) in the blended network: linear action values Q(i) behind two
    hidden layers, a critic unit that reads the winner with a fixed weight (V = Q(a)), accumulating
    traces cut when exploration leaves the winner, rewards scaled down by the spread of the return,
    a bounded step, and a running average of the policy that :meth:`predict` acts with. The
    paper's configuration (sigmoid units, a sigmoid critic over all of them, conjugate traces, no
    average) is ``SelfReflectAC("BlendedPolicy", env, **paper_hyperparameters())``.
    ``docs/ALGORITHM.md`` has both and the measurements behind them.

    :param policy: the policy: ``"BlendedPolicy"`` or a :class:`BlendedPolicy` subclass
    :param env: the environment (one: the traces are per episode, so ``n_envs`` must be 1)
    :param learning_rate: step size α_w of the critic's weights, and the actor's α_θ unless
        ``actor_learning_rate`` is given (the default critic, V = Q(a), has no weight of its own, so
        there it is the actor's step alone): a number, a schedule, or ``"lin_<x>"``; under the
        overshoot bound (``kappa``) it is an upper bound of the step
    :param actor_learning_rate: actor step size α_θ (default: ``learning_rate``; the paper's
        configuration takes ~100× the critic's, ``docs/ALGORITHM.md``). When the actor layer is a
        policy (``policy_kwargs=dict(actor_output="policy")``), the policy's step size α_π instead:
        θ ← θ + α_π δ e_π with the policy's own accumulating trace
        e_π ← γλ e_π + ∇[log π(a_t|s_t) + c sign(δ_t) H(π(s_t))] (streaming AC(λ)'s, Elsayed et al.
        2024), beside the value's step on the same θ by ``learning_rate``
    :param gamma: discount factor γ
    :param trace_lambda: λ of both accumulating traces
    :param trace_mode: ``"conjugate"`` (λ_t from a conjugate-gradient β_t, eq. 7, 11, 12) or
        ``"accumulating"`` (fixed λ, eq. 15, 16)
    :param beta_rule: conjugate β: ``"PR"`` (Polak–Ribière, clipped at 0), ``"FR"``, ``"HS"``
    :param lambda_max: upper bound of the conjugate λ_t
    :param rho: regulariser ρ of reflect (θ ← ρθ + L) and rewind (θ ← (θ − L)/ρ)
    :param cut_traces_on_exploration: zero both eligibility traces when an exploratory action differs
        from the winner (Watkins's Q(λ): with the ``"unit"`` head the TD target is greedy)
    :param scale_rewards: learn from rewards divided by the running standard deviation of the
        discounted return when it exceeds 1 (streaming deep RL's reward scaling, only ever
        downward); the episode returns reported stay the environment's
    :param kappa: overshoot bound κ of both groups' steps, α / max(1, α κ ‖e‖₂ ‖∇V(s_t)‖₂), so
        that the first-order change of V(s) by one group's update is at most |δ|/κ for every state
        whose gradient is no larger than that of s_t (Cauchy–Schwarz), whatever the scale of the
        features; ``None``: the plain step α
    :param policy_kappa: overshoot bound κ_π of the policy's step, streaming deep RL's ObGD:
        α_π / max(1, α_π κ_π max(1, |δ|) ‖e_π‖₁), so that the step is never longer than 1/κ_π (in the
        2-norm, ≤ the 1-norm), however small the gradient that brought the trace there
        (``None``: the plain step); streaming AC(λ) takes 3, the one-hot worlds and Acrobot learn
        with 0.3 (steps up to 3.3, ``docs/history/BENCHMARKS.md``, "Issue 38")
    :param ent_coef: c, the weight of the policy's entropy in its update, signed by the TD error
        (the entropy is raised when the action did better than expected, as its log-probability is)
    :param exploration_fraction: fraction of training over which ε decays (action values only: a
        policy explores by its own draws)
    :param exploration_episodes: decay ε over this many episodes instead (a run stopped after N
        episodes, e.g. by ``StopTrainingOnMaxEpisodes``, reaches the final ε within them)
    :param exploration_initial_eps: initial ε of the ε-greedy exploration
    :param exploration_final_eps: final ε
    :param average_share: :meth:`predict` acts with a running average of the policy (its weights
        and feature statistics) over about this share of the updates so far: polynomial-decay
        averaging, A ← A + (w − A) (1 + η) / (n + η) after update n with 1 + η = 1 / share
        (Shamir & Zhang, 2013), which averages out the noise that one-sample updates carry in a
        stochastic world. Learning, reflection and rewind change the learning parameters only; the
        average follows them. ``None``: :meth:`predict` acts with the learning parameters (the paper)
    :param success_key: the ``info`` key by which the learner judges, at an episode's end, whether
        it succeeded (SB3's ``"is_success"``), the judgement its reflection decides by; when absent,
        or with ``None``, success is "terminated, not truncated" (a simulated world's ``is_success``
        is ground truth the robot would not have); an episode cut by the time limit never succeeded
        (:func:`~sb3_selfreflect.common.episodes.episode_success`). Each record in
        :attr:`episode_history` keeps both: the world's ``success`` and this ``judged_success``
    :param stats_window_size: window of the rollout statistics (episode reward, length, success)
    :param tensorboard_log: TensorBoard log folder (``None``: no TensorBoard)
    :param policy_kwargs: keyword arguments of the policy
    :param verbose: 0 silent, 1 training summaries, 2 debug
    :param seed: seed of the random generators
    :param device: torch device; the network is small, the CPU is fastest
    :param _init_setup_model: build the network at creation

    Two switches between calls of :meth:`learn` are attributes, not hyperparameters (saved with
    the model):

    :ivar learning_enabled: learn online (``True`` at creation); ``False`` is the paper's cool-down
        inside :meth:`learn`: greedy actions, no updates, no reflection, episodes still recorded
    :ivar cooldown_learning_traces: with ``learning_enabled = False``, still compute each step's
        update into the learning traces without applying it, so that a cool-down episode can be
        reflected on (the paper reflected on its episode 31); such an episode cannot be rewound
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"BlendedPolicy": BlendedPolicy}
    policy: BlendedPolicy
    exploration_schedule: Schedule

    def __init__(
        self,
        policy: str | type[BlendedPolicy],
        env: GymEnv | str | None,
        learning_rate: float | str | Schedule = 1.0,
        actor_learning_rate: float | str | Schedule | None = None,
        gamma: float = 0.99,
        trace_lambda: float = 0.8,
        trace_mode: TraceMode = "accumulating",
        beta_rule: BetaRule = "PR",
        lambda_max: float = 0.9,
        rho: float = 1.0,
        cut_traces_on_exploration: bool = True,
        scale_rewards: bool = True,
        kappa: float | None = 2.0,
        policy_kappa: float | None = 0.3,
        ent_coef: float = 0.01,
        exploration_fraction: float = 0.5,
        exploration_episodes: int | None = None,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        average_share: float | None = 0.05,
        success_key: str | None = "is_success",
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(env, VecEnv) and env.num_envs != 1:  # before SB3's own refusal, which names no reason
            raise ValueError(
                f"SelfReflectAC trains on one environment (its traces belong to one episode), got n_envs={env.num_envs}"
            )
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,  # type: ignore[arg-type]  # a "lin_<x>" string is parsed in _setup_model
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=False,
            seed=seed,
        )
        if self.env is not None and not isinstance(self.action_space, spaces.Discrete):
            raise ValueError(
                f"SelfReflectAC needs a Discrete action space (one actor unit per action), got {self.action_space}"
            )
        self.actor_learning_rate = actor_learning_rate
        self.gamma = gamma
        self.trace_lambda = trace_lambda
        self.trace_mode = trace_mode
        self.beta_rule = beta_rule
        self.lambda_max = lambda_max
        self.rho = rho
        self.cut_traces_on_exploration = cut_traces_on_exploration
        self.scale_rewards = scale_rewards
        self.kappa = kappa
        self.policy_kappa = policy_kappa
        self.ent_coef = ent_coef
        self.exploration_fraction = exploration_fraction
        self.exploration_episodes = exploration_episodes
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.average_share = average_share
        self.learning_enabled = True
        self.cooldown_learning_traces = False
        self.success_key = success_key
        self.exploration_rate = exploration_initial_eps
        self.episode_history: list[EpisodeRecord] = []
        self.n_reflected = 0
        self.n_rewound = 0
        self.n_averaged = 0  # updates in the average (average_share)
        self._rng = np.random.default_rng(seed)
        # predict(deterministic=False) draws from its own generator: evaluating never changes training.
        self._predict_rng = np.random.default_rng(None if seed is None else seed + 1)
        self._episode_length = 0
        self._episode_return = 0.0
        self._decision_pending = False
        # The episode's chain of transitions, for the replay form of reflection: kept only when asked
        # for (record_chain, set by SelfReflectionCallback), and only until the episode is decided.
        self.record_chain = False
        self._chain: list[Transition] = []
        self._obs_cache: tuple[Any, th.Tensor] | None = None  # (an observation, its tensor)
        # Plain floats, saved with the model's data: a load replaces this one before _setup_model runs.
        self.reward_scaler = RewardScaler(self.gamma)
        if _init_setup_model:
            self._setup_model()

    def _validate_hyperparameters(self) -> None:
        checks = {
            "gamma": self.gamma,
            "trace_lambda": self.trace_lambda,
            "lambda_max": self.lambda_max,
            "exploration_fraction": self.exploration_fraction,
            "exploration_initial_eps": self.exploration_initial_eps,
            "exploration_final_eps": self.exploration_final_eps,
        }
        for name, value in checks.items():
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name}={value!r} is out of range: it must lie in [0, 1]")
        if not self.rho > 0:
            raise ValueError(f"rho={self.rho!r} must be > 0 (rewind divides by it)")
        if self.average_share is not None and (
            isinstance(self.average_share, bool) or not 0.0 < self.average_share <= 1.0
        ):
            raise ValueError(f"average_share={self.average_share!r} must lie in (0, 1] (or None: no averaging)")
        for name, bound in (("kappa", self.kappa), ("policy_kappa", self.policy_kappa)):
            if bound is not None and not bound > 0:
                raise ValueError(f"{name}={bound!r} must be > 0 (or None: no overshoot bound)")
        if not self.ent_coef >= 0:
            raise ValueError(f"ent_coef={self.ent_coef!r} must be >= 0")
        if self.exploration_episodes is not None and not (
            isinstance(self.exploration_episodes, int) and self.exploration_episodes >= 1
        ):
            raise ValueError(f"exploration_episodes={self.exploration_episodes!r} must be a positive integer or None")

    def _setup_model(self) -> None:
        self._validate_hyperparameters()
        self.lr_schedule = as_schedule(self.learning_rate, "learning_rate")
        self.actor_lr_schedule = (
            self.lr_schedule
            if self.actor_learning_rate is None
            else as_schedule(self.actor_learning_rate, "actor_learning_rate")
        )
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        self.set_random_seed(self.seed)
        policy_class = self.policy_class
        if not (isinstance(policy_class, type) and issubclass(policy_class, BlendedPolicy)):
            raise TypeError(f"SelfReflectAC needs a BlendedPolicy (or a subclass), got {policy_class!r}")
        self.policy = policy_class(self.observation_space, self.action_space, **self.policy_kwargs).to(self.device)
        self._critic_params = self.policy.critic_parameters()
        self._actor_params = self.policy.actor_parameters()
        self._critic_flat = _share_one_tensor(self._critic_params)
        self._actor_flat = _share_one_tensor(self._actor_params)
        n_critic, n_actor = len(self._critic_flat), len(self._actor_flat)
        # Each step's ∇V(s) and update are written into these, laid out as the flat parameters: a fresh
        # tensor of the actor's size each step cost an allocation and its page faults.
        self._critic_gradient, self._actor_gradient = th.zeros_like(self._critic_flat), th.zeros_like(self._actor_flat)
        self._gradient_views: dict[th.Tensor, th.Tensor] = dict(
            zip(
                [*self._critic_params, *self._actor_params],
                [
                    *_views(self._critic_gradient, self._critic_params),
                    *_views(self._actor_gradient, self._actor_params),
                ],
            )
        )
        self._step_buffers = (th.zeros_like(self._critic_flat), th.zeros_like(self._actor_flat))
        options = (self.trace_mode, self.beta_rule, self.lambda_max, self.device)
        self.critic_trace = EligibilityTrace(n_critic, self.gamma, self.trace_lambda, *options)
        self.actor_trace = EligibilityTrace(n_actor, self.gamma, self.trace_lambda, *options)
        self.critic_learning_trace = th.zeros(n_critic, device=self.device)
        self.actor_learning_trace = th.zeros(n_actor, device=self.device)
        # The policy's own trace, gradient and step over θ, when the actor layer is a policy.
        self.policy_trace: EligibilityTrace | None = None
        self._policy_gradient: th.Tensor | None = None
        self._policy_gradient_views: dict[th.Tensor, th.Tensor] = {}
        self._policy_step: th.Tensor | None = None
        self._pending_policy: tuple[th.Tensor, ForwardPass, int] | None = None
        # The compiled step over these tensors (native.py), bound by learn(): loading rebinds them.
        self._compiled_step: PolicyStep | None = None
        if self.policy_actor:
            self.policy_trace = EligibilityTrace(n_actor, self.gamma, self.trace_lambda, device=self.device)
            self._policy_gradient = th.zeros_like(self._actor_flat)
            views = _views(self._policy_gradient, self._actor_params)
            self._policy_gradient_views = dict(zip(self._actor_params, views))
            self._policy_step = th.zeros_like(self._actor_flat)
            self.exploration_rate = 0.0  # a policy explores by its draws: predict adds no ε
        self.averaged_policy = copy.deepcopy(self.policy) if self.average_share is not None else None
        # The tensors the average moves, and the learning ones it moves towards (detached views of both).
        self._averaging: tuple[list[th.Tensor], list[th.Tensor]] = ([], [])
        if self.averaged_policy is not None:
            for average, online in zip(self.averaged_policy.state_dict().values(), self.policy.state_dict().values()):
                if average.is_floating_point():
                    self._averaging[0].append(average)
                    self._averaging[1].append(online)

    @classmethod
    def load(
        cls: type[SelfSelfReflectAC],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfSelfReflectAC:
        """
        SB3's, but a damaged archive, or one with a member torch cannot read (a ``policy.pth`` that is
        no saved state), is a ``ValueError`` that names the file; torch's own message would advise
        ``weights_only=False``, which runs whatever code such a file holds.
        """
        try:
            return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        except (pickle.UnpicklingError, EOFError) as error:
            raise ValueError(
                f"cannot load the model {path}: one of its files is not a saved torch state (damaged, or not "
                f"written by SB3's save): {type(error).__name__}"
            ) from error

    def set_parameters(
        self,
        load_path_or_dict: str | dict[str, Any],
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """
        SB3's, but a model saved without an average (``average_share=None``, or saved before the
        option existed) loaded with one starts its average from its policy: it acts as it did; and
        one saved with an average loaded without (``load(path, average_share=None)``) leaves it out.
        """
        if isinstance(load_path_or_dict, dict):
            params = load_path_or_dict
        else:
            _, params, _ = load_from_zip_file(load_path_or_dict, device=device)
        if self.averaged_policy is None:
            params = {name: value for name, value in params.items() if name != "averaged_policy"}
        elif "averaged_policy" not in params:
            params = {**params, "averaged_policy": params["policy"]}
        super().set_parameters(params, exact_match, device)

    def _excluded_save_params(self) -> list[str]:
        derived = [
            *("_critic_params", "_actor_params", "_critic_flat", "_actor_flat", "_averaging", "_obs_cache"),
            *("_critic_gradient", "_actor_gradient", "_gradient_views", "_step_buffers"),
            *("_policy_gradient", "_policy_gradient_views", "_policy_step", "_pending_policy", "_compiled_step"),
        ]
        return [*super()._excluded_save_params(), *derived, "_chain"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        trace_tensors = [
            f"{trace}.{tensor}"
            for trace in ("critic_trace", "actor_trace")
            for tensor in ("trace", "prev_gradient", "prev_direction")
        ]
        if self.policy_trace is not None:
            trace_tensors.append("policy_trace.trace")
        policies = ["policy"] if self.averaged_policy is None else ["policy", "averaged_policy"]
        return policies, [*trace_tensors, "critic_learning_trace", "actor_learning_trace"]

    # --- acting -----------------------------------------------------------------------------

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        The winner of the actor layer of :attr:`acting_policy`, or with probability ε
        (``deterministic=False``) a random action.

        :param observation: the input observation (one or a batch)
        :param state: unused (no recurrent state)
        :param episode_start: unused
        :param deterministic: greedy: always the winner
        :return: the action(s) and ``None``
        """
        actions, state = self.acting_policy.predict(observation, state, episode_start, deterministic)
        if not deterministic:
            n_actions = self.policy.n_actions
            rng = self._predict_rng
            if np.ndim(actions) == 0:
                if rng.random() < self.exploration_rate:
                    actions = np.array(rng.integers(n_actions))
            else:
                explore = rng.random(len(actions)) < self.exploration_rate
                actions = np.where(explore, rng.integers(n_actions, size=len(actions)), actions)
        return actions, state

    @property
    def acting_policy(self) -> BlendedPolicy:
        """The policy :meth:`predict` and the cool-down act with: the average (``average_share``), or the learner."""
        return self.policy if self.averaged_policy is None else self.averaged_policy

    def _update_average(self) -> None:
        """One step of the polynomial-decay average towards the learning policy, after an applied update."""
        if self.average_share is None:
            return
        self.n_averaged += 1
        eta_plus_one = 1.0 / self.average_share
        rate = eta_plus_one / (self.n_averaged + eta_plus_one - 1.0)
        if self._compiled_step is not None:
            self._compiled_step.average(rate)
            self._forget_feature_std(self.averaged_policy)
            return
        # One call for all the tensors (torch.optim's multi-tensor path): a loop of lerp_ cost 2x.
        th._foreach_lerp_(*self._averaging, rate)

    def _obs_tensor(self, observation: Any) -> th.Tensor:
        """One observation, or a batch of one, as the policy's input tensor."""
        # Straight from the env whose space was checked at setup: BasePolicy.obs_to_tensor would
        # check it again and look the device up through every parameter, twice per learning step.
        shape: tuple[int, ...] = self.observation_space.shape or ()
        batch = th.as_tensor(np.asarray(observation)).reshape((-1, *shape))
        return batch.to(self.device)

    # --- learning ---------------------------------------------------------------------------

    def learn(
        self: SelfSelfReflectAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "SelfReflectAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfSelfReflectAC:
        """
        Learn online for ``total_timesteps`` environment steps.

        :param total_timesteps: number of environment steps
        :param callback: callback(s) called after every step, e.g. :class:`SelfReflectionCallback`
        :param log_interval: dump the logs every this many episodes
        :param tb_log_name: name of the TensorBoard run
        :param reset_num_timesteps: restart the step counter (and the environment)
        :param progress_bar: show a progress bar (needs tqdm and rich)
        :return: the trained model
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        assert self._last_episode_starts is not None
        if self._episode_length > 0 and self._last_episode_starts[0]:
            warnings.warn(
                f"the environment was reset in the middle of an episode ({self._episode_length} steps, e.g. a model "
                "saved mid-episode and loaded): that episode's learning traces are dropped, it will not be "
                "reflected on or rewound",
                stacklevel=2,
            )
        self._bind_compiled_step()
        callback.on_training_start(locals(), globals())
        callback.on_rollout_start()
        while self.num_timesteps < total_timesteps:
            if not self._learning_step(callback, log_interval):
                break
        callback.on_rollout_end()
        callback.on_training_end()
        return self

    def _bind_compiled_step(self) -> None:
        """The compiled step over this model's tensors (loading rebinds them), where it covers the configuration."""
        self._compiled_step = compiled_step(self)

    def _learning_step(self, callback: BaseCallback, log_interval: int | None) -> bool:
        """One environment step and its online update; returns whether training goes on."""
        assert self.env is not None and self._last_obs is not None and self._last_episode_starts is not None
        if self._last_episode_starts[0]:
            self._begin_episode()
        self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
        self.exploration_rate = self._exploration_now()
        learning = self.learning_enabled
        tracing = learning or self.cooldown_learning_traces
        # s_t is the last step's s_{t+1}: its tensor is reused while the observation is the same object.
        cache = self._obs_cache
        obs_tensor = cache[1] if cache is not None and cache[0] is self._last_obs else self._obs_tensor(self._last_obs)

        if tracing:
            action, value, critic_gradient, actor_gradient = self._act_with_gradients(obs_tensor, learning)
        else:
            with th.no_grad():
                action = int(self.acting_policy.winners(self.acting_policy.q_values(obs_tensor)).item())

        new_obs, rewards, dones, infos = self.env.step(np.array([action]))
        self.num_timesteps += 1
        reward = float(rewards[0])
        done = bool(dones[0])
        info = infos[0]
        truncated = bool(info.get("TimeLimit.truncated", False))
        self._check_finite(reward, new_obs, info.get("terminal_observation"))

        if tracing:
            next_obs = None if done and not truncated else (info["terminal_observation"] if done else new_obs)
            learned_reward = self.reward_scaler.scale(reward) if self.scale_rewards else reward
            next_tensor = None if next_obs is None else self._obs_tensor(next_obs)
            if next_tensor is not None and not done:
                self._obs_cache = (new_obs, next_tensor)
            td_error = learned_reward + self.gamma * self._value(next_tensor) - value
            self._update(critic_gradient, actor_gradient, td_error, apply=learning)
            if learning:
                self._update_average()
            if self.record_chain:
                bumped = bool(info.get("collided", False))
                self._chain.append(Transition(obs_tensor, action, learned_reward, next_tensor, bumped))

        self._episode_length += 1
        self._episode_return += reward
        self._update_info_buffer(infos, dones)
        if done:
            self._end_episode(info, truncated, learning)
        self._last_obs = new_obs  # type: ignore[assignment]
        self._last_episode_starts = dones

        callback.update_locals(locals())
        continue_training = callback.on_step()
        if done and log_interval and self._episode_num % log_interval == 0:
            self.dump_logs()
        return continue_training

    def _value(self, obs_tensor: th.Tensor | None) -> float:
        """V(s'), 0 when the episode terminated (``obs_tensor`` None)."""
        if obs_tensor is None:
            return 0.0
        if self._compiled_step is not None:
            return self._compiled_step.value(self._compiled_features(obs_tensor))
        with th.no_grad():
            return float(self.policy.predict_values(obs_tensor).item())

    @property
    def policy_actor(self) -> bool:
        """Whether the actor layer is a softmax policy (``actor_output="policy"``) rather than action values."""
        return self.policy.actor_output == "policy"

    def _exploration_now(self) -> float:
        """ε of this step: by episodes (``exploration_episodes``) or by the step schedule; 0 for a policy."""
        if self.policy_actor:
            return 0.0
        if self.exploration_episodes is None:
            return float(self.exploration_schedule(self._current_progress_remaining))
        done = min(1.0, self._episode_num / self.exploration_episodes)
        return self.exploration_initial_eps + done * (self.exploration_final_eps - self.exploration_initial_eps)

    def _act_with_gradients(self, obs_tensor: th.Tensor, explore: bool) -> tuple[int, float, th.Tensor, th.Tensor]:
        """
        Choose the action (ε-greedy if ``explore``, which also adds s to the feature statistics; a draw
        from a policy) and take ∇V(s) for both parameter groups (:meth:`_value_and_gradients`). With
        a policy, V(s) only: ∇V(s) waits, with the policy's own gradient, for the TD error's sign,
        and :meth:`_update` takes both by one backward sweep into the tensors returned here.
        """
        if self._compiled_step is not None:
            # The draw's uniform first: the eager step draws it after the forward pass, the same number.
            uniform = self._rng.random() if explore else 0.0
            action, value = self._compiled_step.act(self._compiled_features(obs_tensor), explore, uniform)
            if explore:
                self._forget_feature_std(self.policy)
            return action, value, self._critic_gradient, self._actor_gradient
        q_values, forward_pass = self.policy.forward_for_gradients(obs_tensor, observe=explore)
        if self.policy_actor:
            action = self._draw(q_values) if explore else int(self.policy.winners(q_values).item())
            self._pending_policy = (q_values, forward_pass, action)
            with th.no_grad():
                value = float(self.policy.value_from_q(q_values).item())
            return action, value, self._critic_gradient, self._actor_gradient
        if explore and self._rng.random() < self.exploration_rate:
            action = int(self._rng.integers(self.policy.n_actions))
            if self.cut_traces_on_exploration and action != int(self.policy.winners(q_values).item()):
                self.critic_trace.reset()
                self.actor_trace.reset()
        else:
            action = int(self.policy.winners(q_values).item())
        return (action, *self._value_and_gradients(q_values, forward_pass, action))

    def _compiled_features(self, obs_tensor: th.Tensor) -> np.ndarray:
        """One observation's features F, unstandardised, as the compiled step reads them."""
        return self.policy.preprocessed_features(obs_tensor)[0].numpy()

    @staticmethod
    def _forget_feature_std(policy: BlendedPolicy | None) -> None:
        """The compiled step wrote ``policy``'s feature statistics: its cached standard deviation is stale."""
        if policy is not None and policy.feature_normalizer is not None:
            policy.feature_normalizer.forget_std()

    def _draw(self, q_values: th.Tensor) -> int:
        """
        An action drawn from π(·|s) by its inverse CDF: numpy's ``Generator.choice(p=π)``, draw for
        draw (its cumulative sum, its normalisation and one uniform), without its checks of p,
        which cost more than the rest of the draw.
        """
        probs = self.policy.probabilities(q_values)[0].double().numpy()
        cdf = np.cumsum(probs / probs.sum())
        cdf /= cdf[-1]
        if not np.isfinite(cdf[-1]):
            raise ValueError(
                f"the policy's probabilities are not finite at step {self.num_timesteps} ({probs}): the actor's "
                "preferences overflowed or are NaN; lower actor_learning_rate or set policy_kappa"
            )
        return int(cdf.searchsorted(self._rng.random(), side="right"))

    def _value_and_gradients(
        self, q_values: th.Tensor, forward_pass: ForwardPass, action: int
    ) -> tuple[float, th.Tensor, th.Tensor]:
        """
        V(s) with the critic reading ``action``, and ∇V(s) for both parameter groups, flat: the
        algorithm's own gradient tensors, which the next call overwrites.
        """
        value = self.policy.value_gradients(q_values, forward_pass, action, self._gradient_views)
        return value, self._critic_gradient, self._actor_gradient

    def _update(self, critic_gradient: th.Tensor, actor_gradient: th.Tensor, td_error: float, apply: bool) -> None:
        """
        Traces, then Δw = α_w δ e_w and Δθ = α_θ δ e_θ (and a policy's Δθ = α_π δ e_π), added to the
        learning traces and, if ``apply``, to the parameters at once.
        """
        if self._compiled_step is not None:
            progress = self._current_progress_remaining
            alphas = self.lr_schedule(progress), self.actor_lr_schedule(progress)
            self.logger.record_mean("train/entropy", self._compiled_step.learn(td_error, *alphas, self.ent_coef, apply))
        else:
            self._eager_update(critic_gradient, actor_gradient, td_error, apply)
        self._n_updates += 1
        self.logger.record_mean("train/td_error", td_error)
        self.logger.record_mean("train/td_error_abs", abs(td_error))
        self.logger.record_mean("train/lambda_critic", self.critic_trace.lambda_t)
        self.logger.record_mean("train/lambda_actor", self.actor_trace.lambda_t)
        if self.trace_mode == "conjugate":
            for name, trace in (("critic", self.critic_trace), ("actor", self.actor_trace)):
                self.logger.record_mean(f"train/beta_{name}", trace.beta)
                self.logger.record_mean(f"train/lambda_{name}_at_0", float(trace.clipped_low))
                self.logger.record_mean(f"train/lambda_{name}_at_max", float(trace.clipped_high))

    def _eager_update(
        self, critic_gradient: th.Tensor, actor_gradient: th.Tensor, td_error: float, apply: bool
    ) -> None:
        """:meth:`_update` by tensor operations: every configuration the compiled step does not cover."""
        if self._pending_policy is not None:
            # Before any step: the gradient is the one of the forward pass that chose the action.
            q_values, forward_pass, action = self._pending_policy
            entropy_coef = self.ent_coef * float(np.sign(td_error))
            entropy = self.policy.policy_gradients(
                q_values, forward_pass, action, entropy_coef, self._policy_gradient_views, self._gradient_views
            )
            self._pending_policy = None
            self.logger.record_mean("train/entropy", entropy)
        critic_alpha, actor_alpha = self._step_sizes()
        critic_step, actor_step = self._step_buffers
        self._update_group(
            self.critic_trace, critic_gradient, critic_alpha,
            self._critic_flat, self.critic_learning_trace, critic_step, td_error, apply,
        )  # fmt: skip
        self._update_group(
            self.actor_trace, actor_gradient, actor_alpha,
            self._actor_flat, self.actor_learning_trace, actor_step, td_error, apply,
        )  # fmt: skip
        if self.policy_trace is not None:
            self._update_policy(td_error, apply)

    def _update_policy(self, td_error: float, apply: bool) -> None:
        """The policy's trace and step Δθ = α_π δ e_π, bounded (``policy_kappa``), into its learning trace."""
        assert self.policy_trace is not None and self._policy_gradient is not None and self._policy_step is not None
        gradient = self._policy_gradient
        e = self.policy_trace.step(gradient, td_error)
        alpha = self.actor_lr_schedule(self._current_progress_remaining)
        if self.policy_kappa is not None:
            alpha /= max(1.0, alpha * self.policy_kappa * max(1.0, abs(td_error)) * float(e.abs().sum()))
        th.mul(e, alpha * td_error, out=self._policy_step)
        if apply:
            self._actor_flat += self._policy_step
        self.actor_learning_trace += self._policy_step

    def _step_sizes(self) -> tuple[float, float]:
        """:return: α of the value's steps on the critic's and on the actor's parameters at this point of training"""
        progress = self._current_progress_remaining
        critic = self.lr_schedule(progress)
        return critic, critic if self.policy_actor else self.actor_lr_schedule(progress)

    def _update_group(
        self,
        trace: EligibilityTrace,
        gradient: th.Tensor,
        alpha: float,
        params: th.Tensor,
        learning_trace: th.Tensor,
        step: th.Tensor,
        td_error: float,
        apply: bool,
    ) -> None:
        """
        One parameter group's trace and step; the step goes into its learning trace in place.

        :param params: the group's parameters as one flat tensor (:func:`_share_one_tensor`)
        :param step: the group's tensor that receives the step
        """
        if not len(params):  # the unit head's critic: nothing to learn, and no time spent on it
            return
        e = trace.step(gradient, td_error)
        th.mul(e, self._bounded(alpha, e, gradient) * td_error, out=step)
        if apply:
            params += step
        learning_trace += step

    def _bounded(self, alpha: float, trace: th.Tensor, gradient: th.Tensor) -> float:
        """The step size α, shrunk so that α κ ‖e‖₂ ‖∇V(s_t)‖₂ stays ≤ 1 (no bound with ``kappa=None``)."""
        if self.kappa is None:
            return alpha
        norms = th.linalg.vector_norm(trace) * th.linalg.vector_norm(gradient)
        return alpha / max(1.0, alpha * self.kappa * float(norms))

    def _check_finite(self, reward: float, observation: Any, terminal_observation: Any) -> None:
        if not np.isfinite(reward):
            raise ValueError(f"non-finite reward {reward} at step {self.num_timesteps} (episode {self._episode_num})")
        for name, obs in (("observation", observation), ("terminal observation", terminal_observation)):
            if obs is not None and np.issubdtype(np.asarray(obs).dtype, np.floating) and not np.isfinite(obs).all():
                raise ValueError(
                    f"non-finite {name} at step {self.num_timesteps} (episode {self._episode_num}): "
                    f"NaN or inf in {np.asarray(obs).ravel()[:8]}..."
                )

    # --- episodes and self-reflection ---------------------------------------------------------

    def _begin_episode(self) -> None:
        """Traces and learning traces start from zero with each episode."""
        self.critic_trace.reset()
        self.actor_trace.reset()
        if self.policy_trace is not None:
            self.policy_trace.reset()
        self.critic_learning_trace.zero_()
        self.actor_learning_trace.zero_()
        self._chain = []
        self.reward_scaler.reset()
        self._episode_length = 0
        self._episode_return = 0.0
        self._decision_pending = False

    def _end_episode(self, info: dict[str, Any], truncated: bool, learned: bool) -> None:
        # The return as SB3's Monitor counted it (the rewards as the world gave them, what
        # rollout/ep_rew_mean shows), where there is one; the buffer's float32 rewards otherwise.
        monitored = info.get("episode")
        self.episode_history.append(
            EpisodeRecord(
                index=len(self.episode_history),
                length=self._episode_length,
                episode_return=float(monitored["r"]) if monitored else self._episode_return,
                success=episode_success(info, truncated),
                truncated=truncated,
                learned=learned,
                end_timestep=self.num_timesteps,
                judged_success=episode_success(info, truncated, self.success_key),
            )
        )
        self._episode_num += 1
        self._decision_pending = learned or self.cooldown_learning_traces
        self._episode_length, self._episode_return = 0, 0.0

    @property
    def decision_pending(self) -> bool:
        """
        Whether the last episode holds learning traces (learning was on, or ``cooldown_learning_traces``)
        and was neither reflected nor rewound yet.
        """
        return self._decision_pending

    def reflect(self, replay_sweeps: int = 0, replay_target: str = "td") -> None:
        """
        Learn the last episode again. With ``replay_sweeps=0`` by its learning traces (eq. 17):
        w ← ρ w + L_w, θ ← ρ θ + L_θ. Otherwise by the paper's other form, "store the chain of
        vector features and estimated target value functions pairs (Fy_t, VT_t)" and learn them
        again: ``replay_sweeps`` backward sweeps over the episode's transitions (:attr:`record_chain`
        must have been on), each an update of the action taken under the same bounded step, towards

        - ``replay_target="td"``: r + γ V(s'), V(s') recomputed from the current parameters;
        - ``replay_target="return"``: the episode's own discounted return from that step, and only
          where it is above the current value (self-imitation learning, Oh et al. 2018: the good
          episode is learned again until the values catch up with it, never pushed past it).

        Clears its learning traces.
        """
        if replay_target not in REPLAY_TARGETS:
            raise ValueError(f"replay_target={replay_target!r} is unknown; expected one of {REPLAY_TARGETS}")
        self._decide("reflect", replay_sweeps, replay_target=replay_target)

    def rewind(self, keep_bumps: bool = False) -> None:
        """
        Forget the last episode (eq. 18): w ← (w − L_w)/ρ, θ ← (θ − L_θ)/ρ. With ρ = 1 the parameters
        return to their values at the start of the episode. With ``keep_bumps``, then learn again its
        transitions that bumped into something (one backward sweep, as :meth:`reflect` replays): a
        failed episode still taught where the walls are. Clears its learning traces.
        """
        self._decide("rewind", replay_sweeps=1 if keep_bumps else 0, bumps_only=True)  # one sweep over the bumps

    def _replay(self, sweeps: int, bumps_only: bool, target: str = "td") -> None:
        """``sweeps`` backward sweeps over the episode's chain (or its bumps), towards ``target`` (:meth:`reflect`)."""
        steps = [t for t in self._chain if t.bumped] if bumps_only else self._chain
        groups = (self._critic_flat, self._actor_flat)
        step_sizes = self._step_sizes()
        returns: list[float] = []
        if target == "return":
            # From the end back; a chain cut before a terminal state bootstraps where it was cut.
            following = 0.0 if not steps or steps[-1].next_obs is None else self._value(steps[-1].next_obs)
            for step in reversed(steps):
                following = step.reward + self.gamma * following
                returns.append(following)
        for _ in range(sweeps):
            for index, step in enumerate(reversed(steps)):
                value, *gradients = self._value_and_gradients(*self.policy.forward_for_gradients(step.obs), step.action)
                if target == "return":
                    error = max(returns[index] - value, 0.0)
                else:
                    error = step.reward + self.gamma * self._value(step.next_obs) - value
                for params, gradient, alpha in zip(groups, gradients, step_sizes):
                    if len(params):
                        params += (self._bounded(alpha, gradient, gradient) * error) * gradient

    def _decide(
        self,
        decision: Literal["reflect", "rewind"],
        replay_sweeps: int = 0,
        bumps_only: bool = False,
        replay_target: str = "td",
    ) -> None:
        if not self._decision_pending:
            raise RuntimeError(
                f"cannot {decision}: no finished learning episode is waiting for a decision "
                "(call it at the end of an episode, once)"
            )
        if decision == "rewind" and not self.episode_history[-1].learned:
            raise RuntimeError("cannot rewind a cool-down episode: its updates were never applied")
        if replay_sweeps and self.policy_actor:
            raise ValueError(
                f"cannot {decision} by replay with a policy actor: the replay learns action values "
                "(reflect with replay_sweeps=0, rewind with keep_bumps=False)"
            )
        if replay_sweeps and not self.record_chain:
            raise RuntimeError(
                f"cannot {decision} by replay: the episode's transitions were not kept "
                "(set record_chain = True before it, as SelfReflectionCallback does)"
            )
        with th.no_grad():
            for params, learning_trace in (
                (self._critic_flat, self.critic_learning_trace),
                (self._actor_flat, self.actor_learning_trace),
            ):
                if decision == "rewind":
                    params.copy_((params - learning_trace) / self.rho)
                elif not replay_sweeps:
                    params.copy_(self.rho * params + learning_trace)
                learning_trace.zero_()
        self._replay(replay_sweeps, bumps_only, replay_target)
        self._chain = []
        if decision == "reflect":
            self.n_reflected += 1
        else:
            self.n_rewound += 1
        self.episode_history[-1].decision = decision
        self._decision_pending = False

    # --- logging ------------------------------------------------------------------------------

    def dump_logs(self) -> None:
        """Write the training statistics to the logger (every ``log_interval`` episodes)."""
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        self.logger.record("time/episodes", self._episode_num, exclude="tensorboard")
        if self.ep_info_buffer:
            self.logger.record("rollout/ep_rew_mean", safe_mean([ep["r"] for ep in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([ep["l"] for ep in self.ep_info_buffer]))
        if self.ep_success_buffer:
            self.logger.record("rollout/success_rate", safe_mean(self.ep_success_buffer))
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self.logger.record("train/learning_rate", self.lr_schedule(self._current_progress_remaining))
        self.logger.record("train/actor_learning_rate", self.actor_lr_schedule(self._current_progress_remaining))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        with th.no_grad():
            self.logger.record("train/critic_param_norm", float(self._critic_flat.norm()))
            self.logger.record("train/actor_param_norm", float(self._actor_flat.norm()))
        self.logger.record("train/critic_trace_norm", float(self.critic_trace.trace.norm()))
        self.logger.record("train/actor_trace_norm", float(self.actor_trace.trace.norm()))
        self.logger.record("reflection/reflected", self.n_reflected)
        self.logger.record("reflection/rewound", self.n_rewound)
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)
