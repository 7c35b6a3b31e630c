"""TensorBoard views of a SelfReflectAC run: the paper's figures, weight histograms, the camera, DeepNRB."""

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Figure, HParam, Image

from sb3_selfreflect.envs.actions import action_name
from sb3_selfreflect.selfreflect_ac import figures
from sb3_selfreflect.selfreflect_ac.selfreflect_ac import SelfReflectAC

# Non-scalar entries go to TensorBoard only.
_TENSORBOARD_ONLY = ("stdout", "log", "json", "csv")
HYPERPARAMETERS = (
    "learning_rate",
    "actor_learning_rate",
    "gamma",
    "trace_mode",
    "beta_rule",
    "trace_lambda",
    "lambda_max",
    "cut_traces_on_exploration",
    "kappa",
    "rho",
    "exploration_initial_eps",
    "exploration_final_eps",
    "exploration_fraction",
)


class PaperFiguresCallback(BaseCallback):
    """
    Every ``every`` episodes, put into TensorBoard: steps per episode with reflect/rewind marks
    (the paper's Fig. 3) and the learned actor/critic parameters (Fig. 4) as figures, histograms of
    each action's actor weights and of the critic weights, and, when the world shows it
    (``VisualGoalWrapper.last_image``), the camera frame. Every episode: ``visual/deep_nrb`` at its
    end, when the world reports it. At the start: the hyperparameters (TensorBoard's HParams tab).

    :param every: episodes between two sets of figures
    :param verbose: verbosity
    """

    model: SelfReflectAC

    def __init__(self, every: int = 5, verbose: int = 0) -> None:
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every={every!r} must be >= 1")
        self.every = every

    def _init_callback(self) -> None:
        if not isinstance(self.model, SelfReflectAC):
            raise TypeError(f"PaperFiguresCallback works with SelfReflectAC, got {type(self.model).__name__}")

    def _on_training_start(self) -> None:
        hparams: dict[str, Any] = {}
        for name in HYPERPARAMETERS:
            value = getattr(self.model, name)
            hparams[name] = value if isinstance(value, int | float | str | bool) else str(value)
        hparams["policy_kwargs"] = str(self.model.policy_kwargs)
        metrics = {"rollout/ep_len_mean": 0.0, "rollout/success_rate": 0.0}
        self.logger.record("hparams", HParam(hparams, metrics), exclude=_TENSORBOARD_ONLY)

    def _on_step(self) -> bool:
        if not self.locals["dones"][0]:
            return True
        info = self.locals["infos"][0]
        if "deep_nrb" in info:
            self.logger.record("visual/deep_nrb", float(info["deep_nrb"]))
        history = self.model.episode_history
        if len(history) % self.every == 0:
            self._figures()
        return True

    def _figures(self) -> None:
        self.logger.record(
            "figures/steps_per_episode",
            Figure(figures.steps_figure(self.model.episode_history, []), close=True),
            exclude=_TENSORBOARD_ONLY,
        )
        policy = self.model.policy
        self.logger.record(
            "figures/parameters", Figure(figures.parameters_figure(policy), close=True), exclude=_TENSORBOARD_ONLY
        )
        theta = policy.actor_layer().weight.detach().cpu()
        for index, row in enumerate(theta):
            self.logger.record(f"weights/actor_{action_name(index)}", row.clone(), exclude=_TENSORBOARD_ONLY)
        self.logger.record(
            "weights/critic", policy.critic_net.weight.detach().cpu().reshape(-1).clone(), exclude=_TENSORBOARD_ONLY
        )
        try:
            image = self.training_env.get_attr("last_image")[0]
        except AttributeError:  # a world without a camera
            return
        self.logger.record("visual/camera", Image(np.asarray(image), "HWC"), exclude=_TENSORBOARD_ONLY)
