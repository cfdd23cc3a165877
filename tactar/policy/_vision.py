"""A small image encoder for the slow policy: enough for a wrist camera at 96x128 on a CPU."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class ImageEncoder(nn.Module):
    """(B, 3, H, W) float in [0, 1] -> (B, out_dim); GroupNorm, so batch size 1 behaves."""

    mean: Tensor  # buffers (register_buffer)
    std: Tensor

    def __init__(self, out_dim: int = 64, width: int = 32) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = 3
        for c in (width // 2, width, 2 * width, 2 * width):
            layers += [nn.Conv2d(channels, c, 3, stride=2, padding=1),
                       nn.GroupNorm(min(8, c), c), nn.Mish()]
            channels = c
        self.net = nn.Sequential(*layers)
        self.head = nn.Linear(channels, out_dim)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))

    def forward(self, images: Tensor) -> Tensor:
        x = (images - self.mean) / self.std
        return self.head(self.net(x).mean(dim=(2, 3)))
