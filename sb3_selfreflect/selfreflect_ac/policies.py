"""The blended actor-critic network: an actor layer of action values feeding a critic unit."""

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, NamedTuple, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

from sb3_selfreflect.common.normalization import RunningMeanVar

CriticActivation = Literal["sigmoid", "linear"]
CRITIC_ACTIVATIONS: tuple[str, ...] = ("sigmoid", "linear")
ActorActivation = Literal["sigmoid", "linear"]
ACTOR_ACTIVATIONS: tuple[str, ...] = ("sigmoid", "linear")
CriticHead = Literal["weighted", "unit", "mean"]
CRITIC_HEADS: tuple[str, ...] = ("weighted", "unit", "mean")
ActorOutput = Literal["values", "policy"]
ACTOR_OUTPUTS: tuple[str, ...] = ("values", "policy")

Activation = Callable[[th.Tensor], th.Tensor]
# The hidden activations whose gradient the policy writes out itself: the forward function, and the
# backward from the upstream gradient and the activation's output, by the kernels autograd runs
# (the same numbers to the bit: a formula of our own rounds differently where the kernel fuses).
# The kernels are called by their overloads (``.default``): an overload packet adds a Python
# dispatch to every call (with the layer norm's, 7 % of the policy actor's step in a profile).
CLOSED_FORM_ACTIVATIONS: dict[type[nn.Module], tuple[Activation, Callable[[th.Tensor, th.Tensor], th.Tensor]]] = {
    nn.Tanh: (th.tanh, th.ops.aten.tanh_backward.default),
    nn.Sigmoid: (th.sigmoid, th.ops.aten.sigmoid_backward.default),
    nn.ReLU: (th.relu, lambda grad, out: th.ops.aten.threshold_backward.default(grad, out, 0)),
    nn.Identity: (lambda x: x, lambda grad, out: grad),
}


# native_layer_norm_backward's output mask: the input's gradient only (no affine parameters).
_INPUT_GRADIENT_ONLY = [True, False, False]


class ForwardPass(NamedTuple):
    """What the closed-form backward (:meth:`BlendedPolicy.value_gradients`) needs of a forward pass."""

    outputs: list[th.Tensor]
    """the actor net's input, then each layer's output"""
    norm_statistics: dict[int, tuple[th.Tensor, th.Tensor]]
    """each norm layer's mean and 1/std of its input, by the layer's index (its backward reads them)"""


class _Layer(NamedTuple):
    """
    One layer of the actor net as the closed-form pass runs it. Its tensors are fields, not captured
    by a function, so that a deep copy of the policy (the average) refers to the copy's own.
    """

    kind: Literal["linear", "norm", "activation"]
    module: nn.Module
    weight: th.Tensor | None = None
    bias: th.Tensor | None = None


def _closed_form_layers(actor_net: nn.Sequential) -> list[_Layer] | None:
    """:return: the layers of ``actor_net``, or ``None`` if one of them has no closed-form gradient here"""
    layers = []
    for module in actor_net:
        if isinstance(module, nn.Linear):
            layers.append(_Layer("linear", module, module.weight, module.bias))
        elif isinstance(module, nn.LayerNorm) and not module.elementwise_affine:
            layers.append(_Layer("norm", module))
        elif type(module) in CLOSED_FORM_ACTIVATIONS:
            layers.append(_Layer("activation", module))
        else:
            return None
    return layers


def _layer_forward(layer: _Layer, x: th.Tensor) -> th.Tensor:
    if layer.kind == "linear":
        return nn.functional.linear(x, layer.weight, layer.bias)  # type: ignore[arg-type]
    if layer.kind == "norm":
        return _norm_forward(layer, x)[0]
    return CLOSED_FORM_ACTIVATIONS[type(layer.module)][0](x)


def _norm_forward(layer: _Layer, x: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """A norm layer's output, and the mean and 1/std of its input (what its backward reads)."""
    module: nn.LayerNorm = layer.module  # type: ignore[assignment]
    # The kernel F.layer_norm runs, without its wrappers.
    return th.native_layer_norm(x, module.normalized_shape, None, None, module.eps)


def _layer_backward(
    layer: _Layer,
    grad: th.Tensor,
    forward_pass: ForwardPass,
    index: int,
    gradients: Sequence[Mapping[th.Tensor, th.Tensor]],
) -> th.Tensor:
    """
    The backward of layer ``index`` for one observation and k output gradients (a row each): row
    j's parameter gradients into ``gradients[j]``, the input's gradients (k rows) returned (the
    first layer's: its output gradients, unchanged, as no one reads them).
    """
    inputs, output = forward_pass.outputs[index], forward_pass.outputs[index + 1]
    if layer.kind == "linear":
        weight: th.Tensor = layer.weight  # type: ignore[assignment]
        # One row, the value actor's: without chunk's cost.
        rows: Sequence[th.Tensor] = grad.chunk(len(gradients)) if len(gradients) > 1 else (grad,)
        for row, destination in zip(rows, gradients):
            th.mm(row.t(), inputs, out=destination[weight])
            if layer.bias is not None:
                destination[layer.bias].copy_(row[0])
        return grad.mm(weight) if index > 0 else grad
    if layer.kind == "norm":
        module: nn.LayerNorm = layer.module  # type: ignore[assignment]
        n_rows = len(grad)
        mean, rstd = forward_pass.norm_statistics[index]
        if n_rows > 1:
            # Copies: the CPU kernel reads mean and 1/std by their data pointer, past a broadcast's one row.
            mean, rstd = mean.expand(n_rows, -1).contiguous(), rstd.expand(n_rows, -1).contiguous()
            inputs = inputs.expand(n_rows, -1)
        return th.ops.aten.native_layer_norm_backward.default(
            grad, inputs, module.normalized_shape, mean, rstd, None, None, _INPUT_GRADIENT_ONLY
        )[0]
    return CLOSED_FORM_ACTIVATIONS[type(layer.module)][1](grad, output)


class BlendedPolicy(BasePolicy):
    """
    One network that is both actor and critic (paper eq. 3)::

        Q(i) = act( Σ_k h(k) θ(i, k) )   actor layer, one unit per action, on the features F
                                         (h = F, or hidden layers of F)
        V    = crit( Σ_i Q(i) w(i) )     critic unit on top of the actor layer

    The action is the winner of the actor layer, argmax_i Q(i). Hidden layers (``net_arch``) sit
    between F and the actor layer; they belong to the actor's parameters θ.

    With ``actor_output="policy"`` the actor layer's units are the preferences of a softmax policy,
    π(i|s) = exp Q(i) / Σ_j exp Q(j), which the algorithm samples from and trains by the policy
    gradient, and the critic unit reads their mean, V = c · (1/n) Σ_i Q(i) with c = ``critic_init``
    fixed (``critic_head="mean"``, the default there). A softmax ignores a shift of every
    preference by the same amount, which is what moves their mean: at the actor layer the
    gradient of V (c/n in every unit) and that of log π(a|s) (one-hot(a) − π, summing to 0) are
    orthogonal, so the value and the policy share the network, the value in the preferences'
    common part and the policy in their differences.

    The defaults make the actor layer linear action values behind two hidden layers of 64, and the
    critic unit read the winner's unit alone with a fixed weight, V = Q(a) (``critic_head="unit"``):
    with SelfReflectAC's defaults that is Watkins's Q(λ) in one blended network. The paper's network
    is ``net_arch=[], with_bias=False, normalize_features=False, actor_activation="sigmoid",
    critic_activation="sigmoid", critic_head="weighted"`` (σ units, σ critic over all of them:
    ``sb3_selfreflect.selfreflect_ac.configurations.PAPER_POLICY_KWARGS``).

    :param observation_space: observation space of the environment
    :param action_space: must be ``Discrete``: one actor unit per action
    :param net_arch: sizes of hidden layers before the actor layer (default ``[64, 64]``, as SB3's
        ``MlpPolicy``; ``[]``: none, as in the paper)
    :param activation_fn: activation of the hidden layers
    :param layer_norm: standardise each hidden layer's pre-activations across its units (a layer norm
        without learned scale or shift, as streaming deep RL's networks, Elsayed et al. 2024); it
        kept CartPole's greedy policy solved and cost slippery FrozenLake (``docs/history/BENCHMARKS.md``)
    :param with_bias: give every actor layer a bias (the paper: none)
    :param actor_activation: ``"sigmoid"`` (the paper: Q(i) in (0, 1)) or ``"linear"`` (Q(i) = Σ_k F(k) θ(i, k),
        action values of any sign and size that never saturate)
    :param critic_activation: ``"sigmoid"`` (the paper: V in (0, 1)) or ``"linear"`` (V = Σ_i Q(i) w(i),
        for returns outside (0, 1))
    :param critic_head: ``"weighted"``: the critic reads every unit, Σ_i Q(i) w(i) (the paper);
        ``"unit"``: winner takes all in the critic too, it reads the unit of the action taken (the
        greedy one, the winner, when no action is given) with one weight fixed at ``critic_init``,
        V = w Q(a): the actor layer holds the action values and the critic learns nothing (a
        learned w multiplies every value: learned, it collapsed to 0 or diverged, ``docs/ALGORITHM.md``);
        ``"mean"``: the mean of the units with a fixed weight, V = ``critic_init`` · (1/n) Σ_i Q(i)
        (the policy actor's). Default: ``"unit"`` for action values, ``"mean"`` for a policy
    :param actor_output: what the actor layer's units are: ``"values"``, action values (the
        winner acts; the gradient of V reaches the winning unit only, as the paper says), or
        ``"policy"``, the preferences of a softmax policy (the critic's gradient then reaches every
        unit it reads; ``"unit"`` is refused: it would read the action's preference as its value)
    :param normalize_features: standardise the features F by their running mean and variance
        (updated by the algorithm through :meth:`q_values`) before the actor layer (the paper: no)
    :param actor_init_std: standard deviation of the normal initial actor weights
    :param critic_init: initial value of every critic weight w(i); positive, so that raising the
        winner's Q raises V and the TD error credits the action it followed
    :param features_extractor_class: features extractor (default: flatten the observation)
    :param features_extractor_kwargs: keyword arguments of the features extractor
    :param normalize_images: divide image observations by 255

    The learning step differentiates V(s) for one state at a time; for a network of linear layers, the
    activations of :data:`CLOSED_FORM_ACTIVATIONS` and layer norms on a features extractor without
    parameters (every network this class builds from its own options), the policy writes that
    gradient out itself, by autograd's own backward kernels: the same numbers, in less than half the
    time of autograd's forward and backward on these small networks (208 against 489 µs a step on
    GridHoming-v0's). Any other module, or a subclass that changes :meth:`q_values` or
    :meth:`value_from_q`, is differentiated by autograd.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        layer_norm: bool = False,
        with_bias: bool = True,
        actor_activation: ActorActivation = "linear",
        critic_activation: CriticActivation = "linear",
        critic_head: CriticHead | None = None,
        actor_output: ActorOutput = "values",
        normalize_features: bool = True,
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
        if actor_activation not in ACTOR_ACTIVATIONS:
            raise ValueError(f"actor_activation={actor_activation!r} is unknown; expected one of {ACTOR_ACTIVATIONS}")
        if actor_output not in ACTOR_OUTPUTS:
            raise ValueError(f"actor_output={actor_output!r} is unknown; expected one of {ACTOR_OUTPUTS}")
        if critic_head is None:
            critic_head = "mean" if actor_output == "policy" else "unit"
        if critic_head not in CRITIC_HEADS:
            raise ValueError(f"critic_head={critic_head!r} is unknown; expected one of {CRITIC_HEADS}")
        if critic_head == ("unit" if actor_output == "policy" else "mean"):
            raise ValueError(
                f"critic_head={critic_head!r} does not go with actor_output={actor_output!r}: the unit head reads "
                "an action value, the mean head the mean of a policy's preferences"
            )
        if net_arch is not None and any(not isinstance(size, int) or size <= 0 for size in net_arch):
            raise ValueError(f"net_arch={net_arch!r}: hidden layer sizes must be positive integers")
        if not actor_init_std >= 0:
            raise ValueError(f"actor_init_std={actor_init_std!r} must be >= 0")
        for name, flag in (
            ("layer_norm", layer_norm),
            ("with_bias", with_bias),
            ("normalize_features", normalize_features),
        ):
            if not isinstance(flag, bool):  # a YAML "no" read as a string would be true
                raise ValueError(f"{name}={flag!r} must be True or False")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images=normalize_images,
        )
        self.net_arch = [64, 64] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.layer_norm = layer_norm
        self.with_bias = with_bias
        self.actor_activation = actor_activation
        self.critic_activation = critic_activation
        self.critic_head = critic_head
        self.actor_output = actor_output
        self.normalize_features = normalize_features
        self.actor_init_std = actor_init_std
        self.critic_init = critic_init
        self.n_actions = int(action_space.n)

        self.features_extractor = self.make_features_extractor()
        self.features_dim = self.features_extractor.features_dim
        self.feature_normalizer = RunningMeanVar((self.features_dim,)) if normalize_features else None
        layers = create_mlp(self.features_dim, self.n_actions, self.net_arch, activation_fn, with_bias=with_bias)
        if layer_norm:  # after each hidden Linear, before its activation; none after the actor layer
            normed: list[nn.Module] = []
            for layer in layers[:-1]:
                normed.append(layer)
                if isinstance(layer, nn.Linear):
                    normed.append(nn.LayerNorm(layer.out_features, elementwise_affine=False))
            layers = [*normed, layers[-1]]
        squash = [nn.Sigmoid()] if actor_activation == "sigmoid" else []
        self.actor_net = nn.Sequential(*layers, *squash)
        critic_inputs = 1 if critic_head == "unit" else self.n_actions
        self.critic_net = nn.Linear(critic_inputs, 1, bias=False)
        if critic_head != "weighted":
            self.critic_net.weight.requires_grad_(False)
        self._init_weights()
        own = type(self).q_values is BlendedPolicy.q_values and type(self).value_from_q is BlendedPolicy.value_from_q
        extractor_learns = any(True for _ in self.features_extractor.parameters())
        self._layers = _closed_form_layers(self.actor_net) if own and not extractor_learns else None
        self._flattens = (
            type(self.features_extractor) is FlattenExtractor
            and type(self).extract_features is BasePolicy.extract_features
        )

    def _init_weights(self) -> None:
        actor_layers = [module for module in self.actor_net if isinstance(module, nn.Linear)]
        for layer in actor_layers[:-1]:
            nn.init.orthogonal_(layer.weight, gain=1.0)
        nn.init.normal_(actor_layers[-1].weight, std=self.actor_init_std)
        share = self.n_actions if self.critic_head == "mean" else 1
        nn.init.constant_(self.critic_net.weight, self.critic_init / share)
        for layer in [*actor_layers, self.critic_net]:
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            layer_norm=self.layer_norm,
            with_bias=self.with_bias,
            actor_activation=self.actor_activation,
            critic_activation=self.critic_activation,
            critic_head=self.critic_head,
            actor_output=self.actor_output,
            normalize_features=self.normalize_features,
            actor_init_std=self.actor_init_std,
            critic_init=self.critic_init,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
        )
        return data

    def critic_parameters(self) -> list[nn.Parameter]:
        """:return: the critic's learned parameters w (none with the ``"unit"`` head)"""
        return [param for param in self.critic_net.parameters() if param.requires_grad]

    def actor_parameters(self) -> list[nn.Parameter]:
        """:return: every other parameter θ: actor layer, hidden layers, features extractor"""
        critic = {id(p) for p in self.critic_net.parameters()}
        return [p for p in self.parameters() if id(p) not in critic]

    def actor_layer(self) -> nn.Linear:
        """:return: the actor layer, whose rows are the action units (the paper's Fig. 4 plots them)"""
        return [module for module in self.actor_net if isinstance(module, nn.Linear)][-1]

    def q_values(self, obs: PyTorchObs, observe: bool = False) -> th.Tensor:
        """
        :param obs: batch of observations
        :param observe: first add the (one) observation's features to the running statistics that
            standardise them (``normalize_features``; the algorithm does it once per learning step)
        :return: the actor layer's outputs Q, shape (batch, n_actions)
        """
        features = self._features(obs, observe)
        if self._layers is None:
            return self.actor_net(features)
        # The same operations as the modules' own forward, without a module call per layer.
        for layer in self._layers:
            features = _layer_forward(layer, features)
        return features

    def forward_for_gradients(self, obs: PyTorchObs, observe: bool = False) -> tuple[th.Tensor, ForwardPass]:
        """
        The forward pass of one observation that :meth:`value_gradients` differentiates.

        :param obs: a batch of one observation
        :param observe: as for :meth:`q_values`
        :return: the Q-values, shape (1, n_actions), and the pass's intermediate values
        """
        if self._layers is None:
            return self.q_values(obs, observe), ForwardPass([], {})
        forward_pass = ForwardPass([], {})
        outputs = forward_pass.outputs
        with th.no_grad():
            outputs.append(self._features(obs, observe))
            for index, layer in enumerate(self._layers):
                if layer.kind == "norm":
                    output, mean, rstd = _norm_forward(layer, outputs[-1])
                    forward_pass.norm_statistics[index] = (mean, rstd)
                    outputs.append(output)
                else:
                    outputs.append(_layer_forward(layer, outputs[-1]))
        return outputs[-1], forward_pass

    def value_gradients(
        self,
        q_values: th.Tensor,
        forward_pass: ForwardPass,
        action: int,
        gradients: Mapping[th.Tensor, th.Tensor],
    ) -> float:
        """
        V(s) with the critic reading ``action``, and ∇V(s) with respect to every learned parameter,
        written into ``gradients``. With action values the gradient reaches the actor through the unit
        of the action taken only (the paper: "learning can occur on the winning action only"; the unit
        head reads that unit alone already); with a policy (``actor_output="policy"``), through every
        unit the critic reads, V being a function of the state alone.

        :param q_values: the Q-values of :meth:`forward_for_gradients`
        :param forward_pass: its intermediate values
        :param action: the action taken
        :param gradients: for each learned parameter, the tensor of its shape that receives ∂V/∂parameter
        :return: V(s)
        """
        layers = self._layers
        every_unit = self.actor_output == "policy"
        if layers is None:
            taken = th.tensor([action], device=q_values.device)
            if self.critic_head == "weighted" and not every_unit:
                mask = nn.functional.one_hot(taken, self.n_actions).to(q_values)
                q_values = q_values.detach() + mask * (q_values - q_values.detach())
            value = self.value_from_q(q_values, taken)[0]
            # A policy's gradient is taken from the same graph afterwards (policy_gradients).
            grads = th.autograd.grad(value, list(gradients), retain_graph=every_unit)
            for param, grad in zip(gradients, grads):
                gradients[param].copy_(grad)
            return float(value.item())
        with th.no_grad():
            readout, output_grad = self._critic_backward(q_values, action, gradients)
            self._backward(layers, output_grad, forward_pass, [gradients])
        return readout

    def _critic_backward(
        self, q_values: th.Tensor, action: int, gradients: Mapping[th.Tensor, th.Tensor]
    ) -> tuple[float, th.Tensor]:
        """
        V(s) and its gradient through the critic unit, under its caller's ``no_grad``: the critic's
        weights' gradient into ``gradients``, and ∂V/∂Q at the actor layer's output returned (shape
        (1, n_actions)).
        """
        weighted = self.critic_head != "unit"
        weight = self.critic_net.weight
        # value_from_q's operations, the unit head's gather as a slice.
        readout = q_values if weighted else q_values[:, action : action + 1]
        value = nn.functional.linear(readout, weight)
        grad_z = th.ones_like(value)  # ∂V/∂z of the critic unit's output z
        if self.critic_activation == "sigmoid":
            value = th.sigmoid(value)
            grad_z = th.ops.aten.sigmoid_backward(grad_z, value)
        if weight.requires_grad:
            th.mm(grad_z.t(), readout, out=gradients[weight])
        if self.actor_output == "policy":
            grad = grad_z.mm(weight)
        else:
            grad = th.zeros_like(q_values)
            grad[0, action] = grad_z.mm(weight)[0, action if weighted else 0]
        return float(value.item()), grad

    def policy_gradients(
        self,
        q_values: th.Tensor,
        forward_pass: ForwardPass,
        action: int,
        entropy_coef: float,
        gradients: Mapping[th.Tensor, th.Tensor],
        value_gradients: Mapping[th.Tensor, th.Tensor] | None = None,
    ) -> float:
        """
        ∇ [log π(a|s) + ``entropy_coef`` · H(π(s))] with respect to the actor's parameters, written
        into ``gradients`` (``actor_output="policy"``). At the actor layer it is
        one-hot(a) − π − c π ⊙ (log π + H), the rest by the same backward as :meth:`value_gradients`.

        :param q_values: the preferences of :meth:`forward_for_gradients`, before any update
        :param forward_pass: its intermediate values
        :param action: the action taken
        :param entropy_coef: c, the weight of the policy's entropy H = −Σ_i π(i) log π(i)
        :param gradients: for each actor parameter, the tensor of its shape that receives the gradient
        :param value_gradients: if given, also receives ∇V(s) as :meth:`value_gradients` writes it, by
            the same backward sweep (the two gradients a batch of two rows through the actor net)
        :return: the entropy H(π(s))
        """
        if self._layers is None:
            if value_gradients is not None:
                self.value_gradients(q_values, forward_pass, action, value_gradients)
            log_probs = th.log_softmax(q_values, dim=1)[0]
            entropy = -(log_probs.exp() * log_probs).sum()
            objective = log_probs[action] + entropy_coef * entropy
            for param, grad in zip(gradients, th.autograd.grad(objective, list(gradients))):
                gradients[param].copy_(grad)
            return float(entropy.detach())
        with th.no_grad():
            log_probs = th.log_softmax(q_values, dim=1)
            probs = log_probs.exp()
            entropy = -(probs * log_probs).sum()
            grad = -probs
            grad.select(1, action).add_(1.0)
            if entropy_coef:
                grad -= entropy_coef * probs * (log_probs + entropy)
            if value_gradients is None:
                self._backward(self._layers, grad, forward_pass, [gradients])
            else:
                value_grad = self._critic_backward(q_values, action, value_gradients)[1]
                self._backward(self._layers, th.cat([value_grad, grad]), forward_pass, [value_gradients, gradients])
        return float(entropy)

    @staticmethod
    def _backward(
        layers: list[_Layer],
        grad: th.Tensor,
        forward_pass: ForwardPass,
        gradients: Sequence[Mapping[th.Tensor, th.Tensor]],
    ) -> None:
        """Back from the actor layer's output gradients ``grad`` (a row each of ``gradients``) through the layers."""
        for index in range(len(layers) - 1, -1, -1):
            grad = _layer_backward(layers[index], grad, forward_pass, index, gradients)

    def preprocessed_features(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: batch of observations
        :return: their features F before the running standardisation (``normalize_features``)
        """
        if self._flattens:
            # FlattenExtractor's one operation without its two module calls (twice a learning step).
            # (A Dict space has no FlattenExtractor: the preprocessed observation is one tensor.)
            preprocessed = cast(th.Tensor, preprocess_obs(obs, self.observation_space, self.normalize_images))
            return preprocessed.flatten(1)
        return self.extract_features(obs, self.features_extractor)

    def _features(self, obs: PyTorchObs, observe: bool) -> th.Tensor:
        features = self.preprocessed_features(obs)
        if self.feature_normalizer is not None:
            if observe:
                self.feature_normalizer.update(features[0])
            features = self.feature_normalizer.normalize(features)
        return features

    def value_from_q(self, q_values: th.Tensor, actions: th.Tensor | None = None) -> th.Tensor:
        """
        :param q_values: actor layer outputs, shape (batch, n_actions)
        :param actions: the actions taken, shape (batch,), for the ``"unit"`` head (default: the greedy ones)
        :return: the critic's V, shape (batch,)
        """
        if self.critic_head == "unit":
            chosen = self.winners(q_values) if actions is None else actions
            q_values = q_values.gather(1, chosen.unsqueeze(1))
        # The critic's Linear without its module call (twice a learning step).
        z = nn.functional.linear(q_values, self.critic_net.weight).squeeze(-1)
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

    def probabilities(self, q_values: th.Tensor) -> th.Tensor:
        """
        :param q_values: actor layer outputs of a policy (``actor_output="policy"``), shape (batch, n_actions)
        :return: π(·|s), the softmax of the preferences, shape (batch, n_actions)
        """
        return th.softmax(q_values.detach(), dim=1)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # Action values: winner takes all, exploration is the algorithm's (ε-greedy), as in SB3's DQN.
        # A policy: its mode, or a draw from it.
        q_values = self.q_values(observation)
        if self.actor_output == "policy" and not deterministic:
            return th.multinomial(self.probabilities(q_values), 1).squeeze(1)
        return self.winners(q_values)
