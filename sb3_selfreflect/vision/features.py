"""
Deep visual features (the paper's §II.E and eq. 1): patch-autoencoder filters, pooled feature maps,
and normalised radial-basis similarities to the goal views (DeepNRB).
"""

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch.nn import functional

from sb3_selfreflect.vision.patch_autoencoder import PatchAutoencoder, sample_patches

GRANULARITIES: tuple[str, ...] = ("cell", "filter")
_FORMAT = "sb3-selfreflect DeepNRBFeatures 1"


class DeepNRBFeatures:
    """
    The feature model: fitted once (goal views + one exploratory episode), then the same file
    serves training, evaluation and the real robot.

    For an image s: normalise it (per-channel mean and std of the exploration images), convolve it
    with the autoencoder's filters (stride ``stride``), apply their sigmoid, average-pool each map
    to a ``pool`` grid: h_f(s). Against each goal view v_j:

        φ_{f,c,j}(s) = exp(−(h_{f,c}(s) − h_{f,c}(v_j))² / 2σ_f²)     granularity="cell"
        φ_{f,j}(s)   = exp(−‖h_f(s) − h_f(v_j)‖² / 2σ_f²)             granularity="filter"

    "cell" keeps one similarity per filter, grid cell c and goal view (the paper's d1 × d2 × f
    features per view); "filter" one per filter and goal view. DeepNRB(s) = max_j mean φ(s) over
    filters (and cells): 1 at a goal view, in [0, 1]. With ``include_codes`` the feature vector
    also holds the pooled maps h_f(s) themselves (d1 × d2 × f values in [0, 1]): what the scene
    looks like, not only how much it looks like home.

    σ_f = k × (median of the same distances from the exploration images to the goal views), with
    k = ``sigma_scale``; by default k is calibrated so that each goal view, compared with the
    *other* goal views, scores DeepNRB = ``calibration_nrb`` on average: a view between two
    snapshots of home then reaches the goal threshold, and (measured on VisualHoming-v0) few views
    away from home do. ``sigma`` fixes σ for every filter instead.

    :param n_filters: hidden units of the autoencoder = filters
    :param patch_size: patch side, pixels
    :param n_patches: patches sampled from the exploration images
    :param stride: convolution stride, pixels
    :param pool: (d1, d2) average-pooling grid
    :param granularity: ``"cell"`` or ``"filter"``
    :param sigma: fixed σ for every filter, or ``None`` to take it from the data
    :param sigma_scale: factor k on the data's median distance, or ``None`` to calibrate it
    :param calibration_nrb: the goal views' leave-one-out DeepNRB that calibrates k
    :param include_codes: append h(s) to the similarities in the feature vector
    :param epochs: autoencoder training steps
    :param seed: seed of the patch sampling and the autoencoder

    After :meth:`fit`, :attr:`mean_square_norm` is the mean ‖F‖² over the fitting images: the
    scale step sizes are set by (see :func:`actor_learning_rate` below).
    """

    def __init__(
        self,
        n_filters: int = 9,
        patch_size: int = 6,
        n_patches: int = 1000,
        stride: int = 3,
        pool: tuple[int, int] = (3, 4),
        granularity: str = "cell",
        sigma: float | None = None,
        sigma_scale: float | None = None,
        calibration_nrb: float = 0.97,
        include_codes: bool = False,
        epochs: int = 1500,
        seed: int = 0,
    ) -> None:
        if granularity not in GRANULARITIES:
            raise ValueError(f"granularity={granularity!r} is unknown; expected one of {GRANULARITIES}")
        for name, value in (("n_filters", n_filters), ("patch_size", patch_size), ("n_patches", n_patches)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}={value!r} must be a positive integer")
        if not isinstance(stride, int) or stride < 1:
            raise ValueError(f"stride={stride!r} must be a positive integer")
        if len(pool) != 2 or min(pool) < 1:
            raise ValueError(f"pool={pool!r} must be two positive integers (d1, d2)")
        if sigma is not None and not sigma > 0:
            raise ValueError(f"sigma={sigma!r} must be > 0")
        if sigma_scale is not None and not sigma_scale > 0:
            raise ValueError(f"sigma_scale={sigma_scale!r} must be > 0")
        if not 0 < calibration_nrb < 1:
            raise ValueError(f"calibration_nrb={calibration_nrb!r} must lie in (0, 1)")
        self.config: dict[str, Any] = dict(
            n_filters=n_filters,
            patch_size=patch_size,
            n_patches=n_patches,
            stride=stride,
            pool=[int(pool[0]), int(pool[1])],
            granularity=granularity,
            sigma=sigma,
            sigma_scale=sigma_scale,
            calibration_nrb=calibration_nrb,
            include_codes=bool(include_codes),
            epochs=epochs,
            seed=seed,
        )
        # Empty until fit() or load().
        self.mean = self.std = self.filters = self.bias = self.goal_codes = self.sigma = np.empty(0, np.float32)
        self.image_shape: tuple[int, ...] | None = None
        self.reconstruction_error: tuple[float, float] | None = None
        self.mean_square_norm = float("nan")

    # --- fitting ------------------------------------------------------------------------------

    def fit(self, images: np.ndarray, goal_views: np.ndarray) -> "DeepNRBFeatures":
        """
        Learn the filters from the exploration images and store the goal views' codes.

        :param images: (N, H, W, 3) uint8 images of the exploratory episode
        :param goal_views: (J, H, W, 3) uint8 snapshots of home
        :return: self
        """
        images, goal_views = self._check(images, "images"), self._check(goal_views, "goal_views")
        if images.shape[1:] != goal_views.shape[1:]:
            raise ValueError(f"goal views are {goal_views.shape[1:]} but the images are {images.shape[1:]}")
        cfg = self.config
        self.image_shape = tuple(int(v) for v in images.shape[1:])
        scaled = images.astype(np.float32) / 255.0
        self.mean = scaled.mean(axis=(0, 1, 2))
        self.std = scaled.std(axis=(0, 1, 2)) + 1e-3
        rng = np.random.default_rng(cfg["seed"])
        patches = sample_patches((scaled - self.mean) / self.std, cfg["n_patches"], cfg["patch_size"], rng)
        autoencoder = PatchAutoencoder(cfg["patch_size"], images.shape[3], cfg["n_filters"])
        losses = autoencoder.fit(patches, epochs=cfg["epochs"], seed=cfg["seed"])
        self.reconstruction_error = (losses[0], losses[-1])
        self.filters, self.bias = autoencoder.filters()
        self.goal_codes = self.codes(goal_views)
        if cfg["sigma"] is not None:
            self.sigma = np.full(cfg["n_filters"], cfg["sigma"], np.float32)
        else:
            distances = self._distances(self.codes(images))  # (N, J, F[, cells])
            axes = (0, 1) if cfg["granularity"] == "filter" else (0, 1, 3)
            median = np.maximum(np.median(distances, axis=axes), 1e-6).astype(np.float32)
            scale = cfg["sigma_scale"] or self._calibrated_scale(median, cfg["calibration_nrb"])
            self.sigma = scale * median
        self.mean_square_norm = float((self.features(images) ** 2).sum(axis=1).mean())
        return self

    def _calibrated_scale(self, median: np.ndarray, target: float) -> float:
        """Bisection (in log scale) for k: mean leave-one-out DeepNRB of the goal views = target."""
        n = len(self.goal_codes)
        if n < 2:
            raise ValueError("calibrating σ needs at least two goal views; give sigma_scale or sigma instead")
        others = ~np.eye(n, dtype=bool)
        distances = self._distances(self.goal_codes)  # (J, J, F[, cells])
        if self.config["granularity"] == "filter":
            distances = distances[..., None]
        base = median[:, None]

        def leave_one_out(scale: float) -> float:
            phi = np.exp(-(distances**2) / (2.0 * (scale * base) ** 2)).reshape(n, n, -1).mean(axis=2)
            return float(np.where(others, phi, -np.inf).max(axis=1).mean())

        low, high = 1e-3, 1e3
        for _ in range(60):
            middle = np.sqrt(low * high)
            low, high = (middle, high) if leave_one_out(middle) < target else (low, middle)
        return float(high)

    @staticmethod
    def _check(images: np.ndarray, name: str) -> np.ndarray:
        images = np.asarray(images)
        if images.ndim == 3:
            images = images[None]
        if images.ndim != 4 or images.shape[3] != 3:
            raise ValueError(f"{name} must be (N, H, W, 3) RGB images, got shape {images.shape}")
        if len(images) == 0:
            raise ValueError(f"{name} is empty")
        return images

    def _require_fitted(self) -> None:
        if self.filters.size == 0:
            raise RuntimeError("the feature model is not fitted: call fit(images, goal_views) or load(path)")

    # --- features -----------------------------------------------------------------------------

    def codes(self, images: np.ndarray) -> np.ndarray:
        """
        :param images: (N, H, W, 3) or (H, W, 3) uint8
        :return: h(s), (N, n_filters, d1 * d2): pooled sigmoid filter responses
        """
        self._require_fitted()
        images = self._check(images, "images")
        if self.image_shape is not None and tuple(images.shape[1:]) != self.image_shape:
            raise ValueError(
                f"images are {tuple(images.shape[1:])}, the feature model was fitted on {self.image_shape}"
            )
        # Channels first before the arithmetic: numpy broadcasts a channel's mean along 19,200 pixels
        # 6x faster than the 3 channels along the last axis (the same numbers).
        channels_first = np.ascontiguousarray(images.transpose(0, 3, 1, 2))
        scaled = (channels_first.astype(np.float32) / 255.0 - self.mean[:, None, None]) / self.std[:, None, None]
        with th.no_grad():
            batch = th.from_numpy(scaled)
            maps = th.sigmoid(
                functional.conv2d(batch, th.from_numpy(self.filters), th.from_numpy(self.bias), self.config["stride"])
            )
            pooled = functional.adaptive_avg_pool2d(maps, tuple(self.config["pool"]))
        return pooled.flatten(2).numpy()

    def _distances(self, codes: np.ndarray, views: np.ndarray | None = None) -> np.ndarray:
        difference = codes[:, None] - (self.goal_codes if views is None else views)[None]  # (N, J, F, cells)
        if self.config["granularity"] == "filter":
            return np.linalg.norm(difference, axis=3)
        return np.abs(difference)

    def similarities(self, images: np.ndarray) -> np.ndarray:
        """:return: φ, (N, J, F) or (N, J, F, cells)"""
        return self._similarities(self.codes(images))

    def _similarities(self, codes: np.ndarray, views: np.ndarray | None = None) -> np.ndarray:
        sigma = self.sigma[:, None] if self.config["granularity"] == "cell" else self.sigma
        return np.exp(-(self._distances(codes, views) ** 2) / (2.0 * sigma**2))

    def nrb(self, codes: np.ndarray, views: np.ndarray | None = None) -> np.ndarray:
        """
        DeepNRB of :meth:`codes` against some views' codes: max over the views of mean φ.

        :param codes: h(s), (N, n_filters, d1 * d2)
        :param views: (J, n_filters, d1 * d2) codes of other views of home; ``None``: the goal views
        :return: (N,) in [0, 1]
        """
        self._require_fitted()
        return self._max_mean(self._similarities(codes, views))

    @staticmethod
    def _max_mean(phi: np.ndarray) -> np.ndarray:
        return phi.reshape(len(phi), phi.shape[1], -1).mean(axis=2).max(axis=1)

    def features_and_nrb(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        :param images: (N, H, W, 3) or (H, W, 3) uint8
        :return: the feature vectors F, (N, n_features) float32 in [0, 1], and DeepNRB, (N,)
        """
        return self.from_codes(self.codes(images))

    def from_codes(self, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:return: :meth:`features_and_nrb` of the images whose :meth:`codes` these are"""
        phi = self._similarities(codes)
        nrb = self._max_mean(phi)
        parts = [phi.reshape(len(phi), -1)]
        if self.config["include_codes"]:
            parts.append(codes.reshape(len(codes), -1))
        return np.concatenate(parts, axis=1).astype(np.float32), nrb

    def features(self, images: np.ndarray) -> np.ndarray:
        """:return: F, (N, n_features) float32"""
        return self.features_and_nrb(images)[0]

    def deep_nrb(self, images: np.ndarray) -> np.ndarray:
        """:return: DeepNRB, (N,) in [0, 1]"""
        return self.features_and_nrb(images)[1]

    @property
    def n_features(self) -> int:
        """Length of the feature vector."""
        self._require_fitted()
        pooled = self.config["pool"][0] * self.config["pool"][1]
        cells = pooled if self.config["granularity"] == "cell" else 1
        codes = self.config["n_filters"] * pooled if self.config["include_codes"] else 0
        return len(self.goal_codes) * self.config["n_filters"] * cells + codes

    # --- persistence --------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """
        Write the fitted model to one ``.npz`` file (no pickle).

        :return: the path written
        """
        self._require_fitted()
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        meta = dict(
            format=_FORMAT,
            config=self.config,
            image_shape=self.image_shape,
            reconstruction_error=self.reconstruction_error,
            mean_square_norm=self.mean_square_norm,
        )
        np.savez(
            path,
            meta=np.array(json.dumps(meta)),
            mean=self.mean,
            std=self.std,
            filters=self.filters,
            bias=self.bias,
            goal_codes=self.goal_codes,
            sigma=self.sigma,
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> "DeepNRBFeatures":
        """
        :param path: a file written by :meth:`save`
        :return: the fitted model
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                if meta.get("format") != _FORMAT:
                    raise ValueError(f"format {meta.get('format')!r}, expected {_FORMAT!r}")
                arrays = {key: data[key] for key in ("mean", "std", "filters", "bias", "goal_codes", "sigma")}
        except (OSError, KeyError, ValueError) as error:  # json.JSONDecodeError is a ValueError
            raise ValueError(f"{path}: cannot read a DeepNRBFeatures file ({error})") from error
        config = dict(meta["config"])
        config["pool"] = tuple(config["pool"])
        model = cls(**config)
        for key, value in arrays.items():
            setattr(model, key, value)
        model.image_shape = tuple(meta["image_shape"])
        first, last = meta["reconstruction_error"]
        model.reconstruction_error = (first, last)
        model.mean_square_norm = meta["mean_square_norm"]
        return model


def actor_learning_rate(features: DeepNRBFeatures, actor_step: float = 50.0) -> float:
    """
    SelfReflectAC's α_θ for these features: ``actor_step`` / mean ‖F‖², the effective step of
    ``actor_learning_rate=actor_step`` on one-hot features (``docs/ALGORITHM.md``, "Scales").

    :param features: a fitted feature model
    :param actor_step: the step on one-hot features
    :return: the actor's learning rate
    """
    features._require_fitted()
    return actor_step / features.mean_square_norm
