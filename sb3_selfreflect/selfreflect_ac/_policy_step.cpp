// The policy actor's learning step for one observation, in plain loops: the arithmetic of
// SelfReflectAC's eager step (selfreflect_ac.py, policies.py) without its ~140 tensor operations,
// whose dispatch, not their arithmetic, is the eager step's cost (docs/RESULTS.md, "Speed").
//
// Every array belongs to the algorithm (numpy views of its torch tensors): the step reads and writes
// them in place, so saving, loading, reflection and rewind see what it did. The Python side
// (native.py) checks which configurations this covers and builds the layer list.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <tuple>
#include <vector>

namespace py = pybind11;

namespace {

enum Kind : int { kLinear = 0, kNorm = 1, kTanh = 2, kSigmoid = 3, kRelu = 4, kIdentity = 5 };

struct Layer {
  int kind;
  int64_t in, out;   // sizes of the layer's input and output
  int64_t weight;    // offset of a linear layer's weight (out x in, row-major) in the flat parameters
  int64_t bias;      // offset of its bias, -1 without
  double eps;        // a norm layer's epsilon
};

// One forward pass: the input, then each layer's output, and each norm layer's 1/std.
struct Pass {
  std::vector<std::vector<float>> outputs;
  std::vector<double> rstd;
};

template <typename T>
T* data_of(py::array& array, const char* name, int64_t size) {
  if (!py::isinstance<py::array_t<T>>(array) || !(array.flags() & py::array::c_style))
    throw py::value_error(std::string(name) + ": a C-contiguous array of the expected dtype is needed");
  if (size >= 0 && array.size() != size)
    throw py::value_error(std::string(name) + ": " + std::to_string(array.size()) + " elements, expected " +
                          std::to_string(size));
  return static_cast<T*>(array.mutable_data());
}

class PolicyStep {
 public:
  PolicyStep(py::array theta, py::array value_trace, py::array policy_trace, py::array learning_trace,
             py::object normaliser, const std::vector<std::tuple<int, int64_t, int64_t, int64_t, int64_t, double>>& layers,
             double critic_weight, double gamma_lambda, double kappa, double policy_kappa,
             std::vector<py::array> averages, std::vector<py::array> onlines)
      : arrays_{theta, value_trace, policy_trace, learning_trace}, averages_(averages), onlines_(onlines),
        critic_weight_(critic_weight), gamma_lambda_(static_cast<float>(gamma_lambda)), kappa_(kappa),
        policy_kappa_(policy_kappa) {
    n_ = theta.size();
    theta_ = data_of<float>(arrays_[0], "theta", -1);
    value_trace_ = data_of<float>(arrays_[1], "value trace", n_);
    policy_trace_ = data_of<float>(arrays_[2], "policy trace", n_);
    learning_trace_ = data_of<float>(arrays_[3], "learning trace", n_);
    for (const auto& [kind, in, out, weight, bias, eps] : layers) layers_.push_back({kind, in, out, weight, bias, eps});
    if (layers_.empty() || layers_.back().kind != kLinear)
      throw py::value_error("the layers must end with the actor layer, a linear one");
    n_in_ = layers_.front().in;
    n_actions_ = layers_.back().out;
    // Every offset and size inside theta and the layers chained: a bad list must not write past an array.
    int64_t width = n_in_;
    for (size_t k = 0; k < layers_.size(); ++k) {
      const Layer& layer = layers_[k];
      const bool linear = layer.kind == kLinear;
      const bool fits = layer.in == width && layer.out > 0 && (linear || layer.out == layer.in) &&
                        (!linear || (layer.weight >= 0 && layer.weight + layer.out * layer.in <= n_)) &&
                        (!linear || layer.bias < 0 || layer.bias + layer.out <= n_) && layer.kind >= kLinear &&
                        layer.kind <= kIdentity;
      if (!fits) throw py::value_error("layer " + std::to_string(k) + " does not fit theta or the layer before it");
      width = layer.out;
    }
    if (!normaliser.is_none()) {
      auto stats = normaliser.cast<std::tuple<py::array, py::array, py::array, double>>();
      arrays_.push_back(std::get<0>(stats));
      arrays_.push_back(std::get<1>(stats));
      arrays_.push_back(std::get<2>(stats));
      count_ = data_of<double>(arrays_[4], "feature count", 1);
      mean_ = data_of<double>(arrays_[5], "feature mean", n_in_);
      m2_ = data_of<double>(arrays_[6], "feature m2", n_in_);
      norm_eps_ = std::get<3>(stats);
    }
    if (averages_.size() != onlines_.size()) throw py::value_error("one online array for each averaged one");
    for (size_t k = 0; k < averages_.size(); ++k)
      if (averages_[k].size() != onlines_[k].size() || averages_[k].dtype().kind() != 'f' ||
          !averages_[k].dtype().is(onlines_[k].dtype()) || !(averages_[k].flags() & py::array::c_style) ||
          !(onlines_[k].flags() & py::array::c_style))
        throw py::value_error("averaged array " + std::to_string(k) + " does not match its online array");
    for (Pass* pass : {&now_, &next_}) {
      pass->outputs.assign(1, std::vector<float>(n_in_));
      for (const Layer& layer : layers_) pass->outputs.emplace_back(layer.out);
      pass->rstd.assign(layers_.size(), 0.0);
    }
    gradient_.resize(n_);
    policy_gradient_.resize(n_);
    probs_.resize(n_actions_);
    log_probs_.resize(n_actions_);
    cdf_.resize(n_actions_);
    preference_gradient_.resize(n_actions_);
    int64_t widest = n_in_;
    for (const Layer& layer : layers_) widest = std::max(widest, layer.out);
    upstream_.resize(widest);
    downstream_.resize(widest);
  }

  // s_t: its features into the running statistics (if learning), the forward pass kept for the
  // backward, pi, and the action: drawn by the uniform u (numpy's Generator.choice, draw for draw),
  // or the winner. Returns the action and V(s_t).
  std::tuple<int64_t, double> act(py::array features, bool learning, double uniform) {
    const float* f = data_of<float>(features, "features", n_in_);
    if (learning && count_ != nullptr) observe(f);
    const double value = forward(f, now_);
    const std::vector<float>& q = now_.outputs.back();
    // pi as the eager step has it, exp(log_softmax(q)), in float32 as torch computes it.
    const float top = *std::max_element(q.begin(), q.end());
    float total = 0;
    for (int64_t i = 0; i < n_actions_; ++i) total += std::exp(q[i] - top);
    const float log_total = std::log(total);
    for (int64_t i = 0; i < n_actions_; ++i) {
      log_probs_[i] = (q[i] - top) - log_total;
      probs_[i] = std::exp(log_probs_[i]);
    }
    if (!learning) {
      action_ = std::max_element(q.begin(), q.end()) - q.begin();
      return {action_, value};
    }
    // Generator.choice(p=pi): the cumulative sum of pi / sum(pi), divided by its last element, searched.
    double sum = 0;
    for (float p : probs_) sum += p;
    double running = 0;
    for (int64_t i = 0; i < n_actions_; ++i) cdf_[i] = running += probs_[i] / sum;
    const double last = cdf_.back();
    if (!std::isfinite(last))
      throw py::value_error("the policy's probabilities are not finite: the actor's preferences overflowed or are "
                            "NaN; lower actor_learning_rate or set policy_kappa");
    action_ = n_actions_ - 1;
    for (int64_t i = 0; i < n_actions_; ++i)
      if (cdf_[i] / last > uniform) {
        action_ = i;
        break;
      }
    return {action_, value};
  }

  // V(s_{t+1}) by the current parameters and statistics.
  double value(py::array features) { return forward(data_of<float>(features, "features", n_in_), next_); }

  // The TD error's update from s_t's pass: grad V and grad [log pi(a) + c sign(td) H] by the backward,
  // both traces, both bounded steps into the parameters (if apply) and the learning trace. Returns H(pi).
  double learn(double td, double alpha, double alpha_policy, double ent_coef, bool apply) {
    // At the preferences, one-hot(a) - pi - c pi (log pi + H), c = ent_coef sign(td), in float32 as the eager step.
    float entropy = 0;
    for (int64_t i = 0; i < n_actions_; ++i) entropy += probs_[i] * log_probs_[i];
    entropy = -entropy;
    const float c = static_cast<float>(ent_coef * ((td > 0) - (td < 0)));
    std::vector<float>& top = preference_gradient_;
    for (int64_t i = 0; i < n_actions_; ++i) {
      top[i] = -probs_[i];
      if (i == action_) top[i] += 1.0f;
      if (c != 0) top[i] -= c * probs_[i] * (log_probs_[i] + entropy);
    }
    backward(top.data(), policy_gradient_.data());
    std::fill(top.begin(), top.end(), static_cast<float>(critic_weight_));
    backward(top.data(), gradient_.data());
    double trace_sq = 0, gradient_sq = 0, policy_l1 = 0;
    for (int64_t i = 0; i < n_; ++i) {
      value_trace_[i] = gamma_lambda_ * value_trace_[i] + gradient_[i];
      policy_trace_[i] = gamma_lambda_ * policy_trace_[i] + policy_gradient_[i];
      trace_sq += static_cast<double>(value_trace_[i]) * value_trace_[i];
      gradient_sq += static_cast<double>(gradient_[i]) * gradient_[i];
      policy_l1 += std::fabs(policy_trace_[i]);
    }
    double a_value = alpha, a_policy = alpha_policy;
    if (kappa_ > 0) a_value /= std::max(1.0, alpha * kappa_ * std::sqrt(trace_sq) * std::sqrt(gradient_sq));
    if (policy_kappa_ > 0)
      a_policy /= std::max(1.0, alpha_policy * policy_kappa_ * std::max(1.0, std::fabs(td)) * policy_l1);
    const float value_scale = static_cast<float>(a_value * td), policy_scale = static_cast<float>(a_policy * td);
    for (int64_t i = 0; i < n_; ++i) {
      const float value_step = value_trace_[i] * value_scale, policy_step = policy_trace_[i] * policy_scale;
      if (apply) theta_[i] = (theta_[i] + value_step) + policy_step;
      learning_trace_[i] = (learning_trace_[i] + value_step) + policy_step;
    }
    return entropy;
  }

  // Each averaged array a moves towards its online one b by torch.lerp's two branches (its CPU kernel
  // fuses the multiply-add, so the last bit may differ).
  void average(double rate) {
    for (size_t k = 0; k < averages_.size(); ++k) {
      if (averages_[k].dtype().itemsize() == 8)
        lerp(static_cast<double*>(averages_[k].mutable_data()), static_cast<const double*>(onlines_[k].data()),
             averages_[k].size(), rate);
      else
        lerp(static_cast<float*>(averages_[k].mutable_data()), static_cast<const float*>(onlines_[k].data()),
             averages_[k].size(), rate);
    }
  }

 private:
  // Welford's update of RunningMeanVar.
  void observe(const float* f) {
    *count_ += 1;
    for (int64_t i = 0; i < n_in_; ++i) {
      const double delta = f[i] - mean_[i];
      mean_[i] += delta / *count_;
      m2_[i] += delta * (f[i] - mean_[i]);
    }
  }

  double forward(const float* f, Pass& pass) {
    std::vector<float>& input = pass.outputs[0];
    if (count_ == nullptr) {
      std::copy(f, f + n_in_, input.begin());
    } else {
      const double n = *count_;
      for (int64_t i = 0; i < n_in_; ++i) {
        const double var = n < 2 ? 1.0 : m2_[i] / (n - 1);
        input[i] = static_cast<float>((f[i] - mean_[i]) / std::sqrt(var + norm_eps_));
      }
    }
    for (size_t k = 0; k < layers_.size(); ++k) {
      const Layer& layer = layers_[k];
      const float* x = pass.outputs[k].data();
      float* y = pass.outputs[k + 1].data();
      switch (layer.kind) {
        case kLinear:
          for (int64_t o = 0; o < layer.out; ++o) {
            const float* row = theta_ + layer.weight + o * layer.in;
            float sum = 0;
            for (int64_t i = 0; i < layer.in; ++i) sum += row[i] * x[i];
            y[o] = layer.bias < 0 ? sum : sum + theta_[layer.bias + o];
          }
          break;
        case kNorm: {
          double mean = 0, var = 0;
          for (int64_t i = 0; i < layer.in; ++i) mean += x[i];
          mean /= layer.in;
          for (int64_t i = 0; i < layer.in; ++i) var += (x[i] - mean) * (x[i] - mean);
          const double rstd = 1.0 / std::sqrt(var / layer.in + layer.eps);
          pass.rstd[k] = rstd;
          for (int64_t i = 0; i < layer.in; ++i) y[i] = static_cast<float>((x[i] - mean) * rstd);
          break;
        }
        case kTanh:
          for (int64_t i = 0; i < layer.in; ++i) y[i] = std::tanh(x[i]);
          break;
        case kSigmoid:
          for (int64_t i = 0; i < layer.in; ++i) y[i] = 1.0f / (1.0f + std::exp(-x[i]));
          break;
        case kRelu:
          for (int64_t i = 0; i < layer.in; ++i) y[i] = x[i] > 0 ? x[i] : 0.0f;
          break;
        default:
          std::copy(x, x + layer.in, y);
      }
    }
    double sum = 0;
    for (float q : pass.outputs.back()) sum += q;
    return critic_weight_ * sum;
  }

  // The gradient of a function of the preferences, whose gradient at them is g, into grad (the flat
  // parameters' layout), through s_t's pass.
  void backward(const float* g, float* grad) {
    std::copy(g, g + n_actions_, upstream_.begin());
    for (int64_t k = static_cast<int64_t>(layers_.size()) - 1; k >= 0; --k) {
      const Layer& layer = layers_[k];
      const float* x = now_.outputs[k].data();
      const float* y = now_.outputs[k + 1].data();
      float* up = upstream_.data();
      switch (layer.kind) {
        case kLinear: {
          for (int64_t o = 0; o < layer.out; ++o) {
            float* row = grad + layer.weight + o * layer.in;
            for (int64_t i = 0; i < layer.in; ++i) row[i] = up[o] * x[i];
            if (layer.bias >= 0) grad[layer.bias + o] = up[o];
          }
          if (k == 0) return;
          float* down = downstream_.data();
          std::fill(down, down + layer.in, 0.0f);
          for (int64_t o = 0; o < layer.out; ++o) {
            const float* row = theta_ + layer.weight + o * layer.in;
            for (int64_t i = 0; i < layer.in; ++i) down[i] += row[i] * up[o];
          }
          std::swap(upstream_, downstream_);
          break;
        }
        case kNorm: {
          // y = (x - mean) rstd: dx = rstd (dy - mean(dy) - y mean(dy y)).
          double mean_dy = 0, mean_dy_y = 0;
          for (int64_t i = 0; i < layer.in; ++i) {
            mean_dy += up[i];
            mean_dy_y += static_cast<double>(up[i]) * y[i];
          }
          mean_dy /= layer.in;
          mean_dy_y /= layer.in;
          for (int64_t i = 0; i < layer.in; ++i)
            up[i] = static_cast<float>(now_.rstd[k] * (up[i] - mean_dy - y[i] * mean_dy_y));
          break;
        }
        case kTanh:
          for (int64_t i = 0; i < layer.in; ++i) up[i] *= 1.0f - y[i] * y[i];
          break;
        case kSigmoid:
          for (int64_t i = 0; i < layer.in; ++i) up[i] *= y[i] * (1.0f - y[i]);
          break;
        case kRelu:
          for (int64_t i = 0; i < layer.in; ++i) up[i] = y[i] > 0 ? up[i] : 0.0f;
          break;
        default:
          break;
      }
    }
  }

  template <typename T>
  static void lerp(T* a, const T* b, int64_t n, double w) {
    const T weight = static_cast<T>(w), rest = static_cast<T>(1 - w);
    for (int64_t i = 0; i < n; ++i) a[i] = w < 0.5 ? a[i] + weight * (b[i] - a[i]) : b[i] - (b[i] - a[i]) * rest;
  }

  std::vector<py::array> arrays_, averages_, onlines_;  // held: the pointers below are into them
  float *theta_, *value_trace_, *policy_trace_, *learning_trace_;
  double *count_ = nullptr, *mean_ = nullptr, *m2_ = nullptr;
  double norm_eps_ = 0;
  std::vector<Layer> layers_;
  int64_t n_, n_in_, n_actions_;
  double critic_weight_;
  float gamma_lambda_;
  double kappa_, policy_kappa_;
  Pass now_, next_;
  std::vector<float> gradient_, policy_gradient_, probs_, log_probs_, upstream_, downstream_, preference_gradient_;
  std::vector<double> cdf_;
  int64_t action_ = 0;
};

}  // namespace

PYBIND11_MODULE(_policy_step, m) {
  m.doc() = "The policy actor's learning step for one observation, in plain loops (see native.py).";
  py::class_<PolicyStep>(m, "PolicyStep")
      .def(py::init<py::array, py::array, py::array, py::array, py::object,
                    const std::vector<std::tuple<int, int64_t, int64_t, int64_t, int64_t, double>>&, double, double,
                    double, double, std::vector<py::array>, std::vector<py::array>>())
      .def("act", &PolicyStep::act)
      .def("value", &PolicyStep::value)
      .def("learn", &PolicyStep::learn)
      .def("average", &PolicyStep::average);
}
