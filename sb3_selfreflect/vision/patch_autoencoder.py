"""The patch autoencoder of the paper's §II.E: small image patches → a few sigmoid units → patches."""

import numpy as np
import torch as th
from torch import nn

from sb3_selfreflect.common.threads import torch_threads


def sample_patches(images: np.ndarray, n_patches: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """
    Cut random square patches out of a set of images.

    :param images: (N, H, W, C) float images
    :param n_patches: how many patches
    :param size: patch side, pixels
    :param rng: random generator
    :return: (n_patches, size * size * C) patches, each flattened in (row, column, channel) order
    """
    n, height, width, _ = images.shape
    if height < size or width < size:
        raise ValueError(f"images of {height}x{width} pixels are smaller than the {size}x{size} patches")
    which = rng.integers(n, size=n_patches)
    rows = rng.integers(height - size + 1, size=n_patches)
    columns = rng.integers(width - size + 1, size=n_patches)
    offsets = np.arange(size)
    patches = images[
        which[:, None, None], rows[:, None, None] + offsets[None, :, None], columns[:, None, None] + offsets
    ]
    return patches.reshape(n_patches, -1)


class PatchAutoencoder(nn.Module):
    """
    input (size²·C) → ``n_hidden`` sigmoid units → linear reconstruction (size²·C).

    The encoder's weights become convolution filters: :meth:`filters`.

    :param patch_size: patch side, pixels
    :param channels: image channels
    :param n_hidden: hidden units (= filters)
    """

    def __init__(self, patch_size: int = 6, channels: int = 3, n_hidden: int = 9) -> None:
        super().__init__()
        self.patch_size, self.channels, self.n_hidden = patch_size, channels, n_hidden
        n_inputs = patch_size * patch_size * channels
        self.encoder = nn.Linear(n_inputs, n_hidden)
        self.decoder = nn.Linear(n_hidden, n_inputs)

    def encode(self, patches: th.Tensor) -> th.Tensor:
        """:return: hidden activations σ(W x + b), (N, n_hidden)"""
        return th.sigmoid(self.encoder(patches))

    def forward(self, patches: th.Tensor) -> th.Tensor:
        return self.decoder(self.encode(patches))

    def filters(self) -> tuple[np.ndarray, np.ndarray]:
        """
        :return: the encoder as convolution filters, (n_hidden, C, size, size) in torch's channel-first
            order, and their biases (n_hidden,)
        """
        weight = self.encoder.weight.detach().cpu().numpy()
        weight = weight.reshape(self.n_hidden, self.patch_size, self.patch_size, self.channels).transpose(0, 3, 1, 2)
        return np.ascontiguousarray(weight), self.encoder.bias.detach().cpu().numpy().copy()

    @torch_threads(1)
    def fit(self, patches: np.ndarray, epochs: int = 1500, learning_rate: float = 0.01, seed: int = 0) -> list[float]:
        """
        Train on the patches (full batch, Adam, mean squared reconstruction error), on one torch
        thread: the same filters whatever the machine's threads.

        :param patches: (N, size²·C) float patches
        :param epochs: gradient steps
        :param learning_rate: Adam step size
        :param seed: torch seed of the initial weights
        :return: the loss after each step
        """
        generator = th.Generator().manual_seed(seed)
        for layer in (self.encoder, self.decoder):
            bound = 1.0 / np.sqrt(layer.in_features)
            with th.no_grad():
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.zero_()
        data = th.as_tensor(patches, dtype=th.float32)
        optimizer = th.optim.Adam(self.parameters(), lr=learning_rate)
        losses = []
        for _ in range(epochs):
            optimizer.zero_grad()
            loss = nn.functional.mse_loss(self(data), data)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        return losses
