"""
Microseconds per forward pass of the layer-norm policy actor's net for one observation, by each
way there is to run it: the policy's own closed-form pass (eager PyTorch, what a learning step
runs twice), TorchScript, ``torch.compile``, numpy, and a C++ extension built at run time
(``torch.utils.cpp_extension.load_inline``, plain loops); and what a call into a C++ extension
costs with nothing to do. It bounds what running the step another way could gain: the step is
~140 small tensor operations whose cost is the dispatch, not the arithmetic (docs/RESULTS.md,
"Speed").

    python scripts/bench_step_backends.py --calls 20000

The C++ rows build one small extension with the host's compiler (about a minute, cached by torch
afterwards); ``--no-cpp`` leaves them out.
"""

import argparse
import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from torch import nn

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC
from sb3_selfreflect.experiments.results import add_result_arguments, publish
from sb3_selfreflect.experiments.sweep import positive_int

CPP_FORWARD = r"""
#include <torch/extension.h>
#include <cmath>
#include <vector>

static void linear(const float* w, const float* b, const float* x, float* y, int64_t out, int64_t in) {
  for (int64_t o = 0; o < out; ++o) {
    float sum = b[o];
    for (int64_t i = 0; i < in; ++i) sum += w[o * in + i] * x[i];
    y[o] = sum;
  }
}

static void norm_tanh(float* y, int64_t n, double eps) {
  double mean = 0, var = 0;
  for (int64_t i = 0; i < n; ++i) mean += y[i];
  mean /= n;
  for (int64_t i = 0; i < n; ++i) var += (y[i] - mean) * (y[i] - mean);
  const double rstd = 1.0 / std::sqrt(var / n + eps);
  for (int64_t i = 0; i < n; ++i) y[i] = std::tanh((y[i] - mean) * rstd);
}

using Tensors = std::vector<torch::Tensor>;

// x (1, in) -> [Linear -> LayerNorm -> tanh] per hidden layer -> Linear
torch::Tensor forward(torch::Tensor x, Tensors weights, Tensors biases, double eps) {
  std::vector<float> h(x.data_ptr<float>(), x.data_ptr<float>() + x.numel()), next;
  for (size_t k = 0; k < weights.size(); ++k) {
    next.resize(weights[k].size(0));
    linear(weights[k].data_ptr<float>(), biases[k].data_ptr<float>(), h.data(), next.data(), next.size(), h.size());
    if (k + 1 < weights.size()) norm_tanh(next.data(), next.size(), eps);
    h.swap(next);
  }
  return torch::from_blob(h.data(), {1, (int64_t)h.size()}).clone();
}

torch::Tensor nothing(torch::Tensor x, Tensors weights, Tensors biases, double eps) {
  return x;
}
"""


def net(x: th.Tensor, weights: list[th.Tensor], biases: list[th.Tensor], eps: float) -> th.Tensor:
    """The actor net of ``net_arch=[64, 64], layer_norm=True`` from its layers' tensors, eagerly."""
    for k in range(len(weights)):
        x = nn.functional.linear(x, weights[k], biases[k])
        if k + 1 < len(weights):
            x = th.tanh(nn.functional.layer_norm(x, x.shape[-1:], eps=eps))
    return x


def microseconds(function: Callable[..., Any], *args: Any, calls: int) -> float:
    for _ in range(calls // 20):
        function(*args)
    start = time.perf_counter()
    for _ in range(calls):
        function(*args)
    return (time.perf_counter() - start) / calls * 1e6


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=positive_int, default=20000, help="timed calls per row")
    parser.add_argument("--no-cpp", action="store_true", help="leave out the C++ extension's rows")
    add_result_arguments(parser, "Speed: one forward of the policy actor's net, by each way to run it")
    return parser


def main() -> None:
    args = parser().parse_args()
    th.set_num_threads(1)
    env = gym.make("GridHoming-v0")
    model = SelfReflectAC("BlendedPolicy", env, seed=0, policy_kwargs={"actor_output": "policy", "layer_norm": True})
    policy = model.policy
    env.observation_space.seed(0)
    obs = th.as_tensor(env.observation_space.sample()).unsqueeze(0)
    linears = [m for m in policy.actor_net if isinstance(m, nn.Linear)]
    weights = [m.weight.detach() for m in linears]
    biases = [m.bias.detach() for m in linears]
    eps = next(m for m in policy.actor_net if isinstance(m, nn.LayerNorm)).eps
    with th.no_grad():
        reference, forward_pass = policy.forward_for_gradients(obs)
    features = forward_pass.outputs[0]  # the actor net's input: the observation's normalised features

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.script is deprecated (torch 2.13)
        scripted = th.jit.script(net)
    start = time.perf_counter()
    compiled = th.compile(net, dynamic=False)
    with th.no_grad():
        compiled(features, weights, biases, eps)
    compile_seconds = time.perf_counter() - start
    np_weights = [w.numpy() for w in weights]
    np_biases = [b.numpy() for b in biases]

    def numpy_net(x: np.ndarray) -> np.ndarray:
        for k, (weight, bias) in enumerate(zip(np_weights, np_biases)):
            x = x @ weight.T + bias
            if k + 1 < len(np_weights):
                centred = x - x.mean()
                x = np.tanh(centred / np.sqrt((centred * centred).mean() + eps))
        return x

    rows: list[tuple[str, Callable[..., Any], tuple[Any, ...]]] = [
        ("the policy's pass (eager, with the features)", policy.forward_for_gradients, (obs,)),
        ("the net alone, eager", net, (features, weights, biases, eps)),
        ("TorchScript (torch.jit.script)", scripted, (features, weights, biases, eps)),
        (f"torch.compile (compiled in {compile_seconds:.0f} s)", compiled, (features, weights, biases, eps)),
        ("numpy", numpy_net, (features.numpy(),)),
    ]
    if not args.no_cpp:
        from torch.utils.cpp_extension import load_inline

        start = time.perf_counter()
        extension = load_inline(
            "step_backends_probe", CPP_FORWARD, functions=["forward", "nothing"], extra_cflags=["-O3"]
        )
        built = time.perf_counter() - start
        rows += [
            (f"C++ extension (built in {built:.0f} s)", extension.forward, (features, weights, biases, eps)),
            ("C++ extension, a call that does nothing", extension.nothing, (features, weights, biases, eps)),
        ]
    print(f"one forward of the layer-norm policy actor's net ({features.shape[1]} features, net_arch [64, 64])")
    table = ["| way | µs a call |", "|---|---|"]
    with th.no_grad():
        for name, function, call_args in rows:
            output = function(*call_args)
            if "nothing" not in name:
                got = th.as_tensor(output[0] if isinstance(output, tuple) else output)
                error = float((got - reference).abs().max())
                if error > 1e-5:
                    raise RuntimeError(f"{name} computes another net: max |difference| {error:.2e}")
            cost = microseconds(function, *call_args, calls=args.calls)
            print(f"  {name:52s} {cost:7.1f} µs")
            table.append(f"| {name} | {cost:.1f} |")
    publish(
        args,
        "\n".join(table),
        f"GridHoming-v0's observation, {args.calls} timed calls a row, one torch thread; every way's output "
        "checked against the policy's own to 1e-5.",
    )


if __name__ == "__main__":
    main()
