"""The blended actor-critic network: an actor layer of action values feeding a critic unit."""

from typing import Any, Literal

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

from sb3_selfreflect.common.normalization import RunningMeanVar

CriticActivation = Literal["sigmoid", "linear"]
CRITIC_ACTIVATIONS: tuple[str, ...] = ("sigmoid", "linear")
CriticHead = Literal["weighted", "winner"]
CRITIC_HEADS: tuple[str, ...] = ("weighted", "winner")


class BlendedPolicy(BasePolicy):
    """
    One network that is both actor and critic (paper eq. 3)::

        Q(i) = σ( Σ_k F(k) θ(i, k) )     actor layer, one sigmoid unit per action
        V    = σ( Σ_i Q(i) w(i) )        critic unit on top of the actor layer

    The action is the winner of the actor layer, argmax_i Q(i). Hidden layers (``net_arch``) may
    sit between the features F and the actor layer; they belong to the actor's parameters θ.

    :param observation_space: observation space of the environment
    :param action_space: must be ``Discrete``: one actor unit per action
    :param net_arch: sizes of hidden layers before the actor layer (default: none, as in the paper)
    :param activation_fn: activation of the hidden layers
    :param with_bias: give every actor layer a bias (default off, as in the paper)
    :param critic_activation: ``"sigmoid"`` (the paper: V in (0, 1)) or ``"linear"`` (V = Σ_i Q(i) w(i),
        for returns outside (0, 1))
    :param critic_head: ``"weighted"``: the critic reads every unit, Σ_i Q(i) w(i) (the paper);
        ``"winner"``: winner takes all in the critic too, it reads the unit of the action taken
        (the greedy one, the winner, when no action is given), Q(a) w(a)
    :param critic_bias: give the critic unit a bias b (V = σ(Σ_i Q(i) w(i) + b) or Σ_i Q(i) w(i) + b);
        ``None``: as ``with_bias``
    :param normalize_features: standardise the features F by their running mean and variance
        (updated by the algorithm with :meth:`observe`) before the actor layer
    :param actor_init_std: standard deviation of the normal initial actor weights
    :param critic_init: initial value of every critic weight w(i); positive, so that raising the
        winner's Q raises V and the TD error credits the action it followed
    :param features_extractor_class: features extractor (default: flatten the observation)
    :param features_extractor_kwargs: keyword arguments of the features extractor
    :param normalize_images: divide image observations by 255
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        with_bias: bool = False,
        critic_activation: CriticActivation = "sigmoid",
        critic_head: CriticHead = "weighted",
        critic_bias: bool | None = None,
        normalize_features: bool = False,
        actor_init_std: float = 0.01,
        critic_init: float = 1.0,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(
                f"BlendedPolicy needs a Discrete action space (one actor unit per action), got {action_space}"
            )
        if critic_activation not in CRITIC_ACTIVATIONS:
            raise ValueError(
                f"critic_activation={critic_activation!r} is unknown; expected one of {CRITIC_ACTIVATIONS}"
            )
        if critic_head not in CRITIC_HEADS:
            raise ValueError(f"critic_head={critic_head!r} is unknown; expected one of {CRITIC_HEADS}")
        if net_arch is not None and any(not isinstance(size, int) or size <= 0 for size in net_arch):
            raise ValueError(f"net_arch={net_arch!r}: hidden layer sizes must be positive integers")
        if not actor_init_std >= 0:
            raise ValueError(f"actor_init_std={actor_init_std!r} must be >= 0")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images=normalize_images,
        )
        self.net_arch = [] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.with_bias = with_bias
        self.critic_activation = critic_activation
        self.critic_head = critic_head
        self.critic_bias = critic_bias
        self.normalize_features = normalize_features
        self.actor_init_std = actor_init_std
        self.critic_init = critic_init
        self.n_actions = int(action_space.n)

        self.features_extractor = self.make_features_extractor()
        self.features_dim = self.features_extractor.features_dim
        self.feature_normalizer = RunningMeanVar((self.features_dim,)) if normalize_features else None
        layers = create_mlp(self.features_dim, self.n_actions, self.net_arch, activation_fn, with_bias=with_bias)
        self.actor_net = nn.Sequential(*layers, nn.Sigmoid())
        self.critic_net = nn.Linear(self.n_actions, 1, bias=with_bias if critic_bias is None else critic_bias)
        self._init_weights()

    def _init_weights(self) -> None:
        actor_layers = [module for module in self.actor_net if isinstance(module, nn.Linear)]
        for layer in actor_layers[:-1]:
            nn.init.orthogonal_(layer.weight, gain=1.0)
        nn.init.normal_(actor_layers[-1].weight, std=self.actor_init_std)
        nn.init.constant_(self.critic_net.weight, self.critic_init)
        for layer in [*actor_layers, self.critic_net]:
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            with_bias=self.with_bias,
            critic_activation=self.critic_activation,
            critic_head=self.critic_head,
            critic_bias=self.critic_bias,
            normalize_features=self.normalize_features,
            actor_init_std=self.actor_init_std,
            critic_init=self.critic_init,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
        )
        return data

    def critic_parameters(self) -> list[nn.Parameter]:
        """:return: the critic's parameters w (and its bias, if any)"""
        return list(self.critic_net.parameters())

    def actor_parameters(self) -> list[nn.Parameter]:
        """:return: every other parameter θ: actor layer, hidden layers, features extractor"""
        critic = {id(p) for p in self.critic_net.parameters()}
        return [p for p in self.parameters() if id(p) not in critic]

    def actor_layer(self) -> nn.Linear:
        """:return: the actor layer, whose rows are the action units (the paper's Fig. 4 plots them)"""
        return [module for module in self.actor_net if isinstance(module, nn.Linear)][-1]

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: batch of observations
        :return: the actor layer's outputs Q, shape (batch, n_actions)
        """
        features = self.extract_features(obs, self.features_extractor)
        if self.feature_normalizer is not None:
            features = self.feature_normalizer.normalize(features)
        return self.actor_net(features)

    def observe(self, obs: PyTorchObs) -> None:
        """
        Add one observation to the running statistics of the features (``normalize_features``).

        :param obs: a batch of one observation
        """
        if self.feature_normalizer is not None:
            with th.no_grad():
                self.feature_normalizer.update(self.extract_features(obs, self.features_extractor)[0])

    def value_from_q(self, q_values: th.Tensor, actions: th.Tensor | None = None) -> th.Tensor:
        """
        :param q_values: actor layer outputs, shape (batch, n_actions)
        :param actions: the actions taken, shape (batch,), for the ``"winner"`` head (default: the greedy ones)
        :return: the critic's V, shape (batch,)
        """
        if self.critic_head == "winner":
            chosen = self.winners(q_values) if actions is None else actions
            q_values = q_values * nn.functional.one_hot(chosen, self.n_actions).to(q_values)
        z = self.critic_net(q_values).squeeze(-1)
        return th.sigmoid(z) if self.critic_activation == "sigmoid" else z

    def winners(self, q_values: th.Tensor) -> th.Tensor:
        """
        :param q_values: actor layer outputs, shape (batch, n_actions)
        :return: the greedy actions, the winners argmax_i Q(i), shape (batch,)
        """
        return q_values.detach().argmax(dim=1)

    def forward(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """
        :param obs: batch of observations
        :return: (Q, V)
        """
        q_values = self.q_values(obs)
        return q_values, self.value_from_q(q_values)

    def predict_values(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: batch of observations
        :return: V, shape (batch,)
        """
        return self.value_from_q(self.q_values(obs))

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # Winner takes all; exploration is the algorithm's (ε-greedy), as in SB3's DQN.
        return self.winners(self.q_values(observation))
