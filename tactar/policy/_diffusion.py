"""Latent Diffusion Policy (LDP): the slow half of Reactive Diffusion Policy.

A conditional 1D U-Net, trained with the DDPM epsilon objective and sampled with deterministic
DDIM, predicts the tokenizer's latent chunk ``(B, t, d)`` from an observation feature vector.
Diffusing over the short latent chunk instead of the raw action chunk is what keeps the slow
loop cheap enough; the fast tokenizer decoder then adds the tactile reactivity.

Everything here is plain torch (no diffusers), runs on CPU in float32, and is deterministic
given a seeded :class:`torch.Generator`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import torch
from torch import Tensor, nn

__all__ = ["ConditionalUnet1D", "DiffusionConfig", "LatentDiffusion", "NoiseScheduler"]


@dataclass(frozen=True)
class DiffusionConfig:
    """Sizes and schedule of the latent diffusion policy."""

    latent_steps: int
    latent_dim: int
    cond_dim: int
    down_dims: tuple[int, ...] = (64, 128)
    kernel_size: int = 3
    step_embed_dim: int = 64
    train_steps: int = 100
    inference_steps: int = 8
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: float | None = None

    def __post_init__(self) -> None:
        if self.latent_steps < 1 or self.latent_dim < 1 or self.cond_dim < 0:
            raise ValueError(
                "latent_steps and latent_dim must be >= 1 and cond_dim >= 0, got "
                f"{self.latent_steps}, {self.latent_dim}, {self.cond_dim}"
            )
        if not self.down_dims or any(d < 1 for d in self.down_dims):
            raise ValueError(f"down_dims must be non-empty positive sizes, got {self.down_dims}")
        factor = 2 ** (len(self.down_dims) - 1)
        if self.latent_steps % factor:
            raise ValueError(
                f"latent_steps must be divisible by 2**(len(down_dims)-1)={factor}, "
                f"got {self.latent_steps}"
            )
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd and >= 1, got {self.kernel_size}")
        if self.step_embed_dim < 2 or self.step_embed_dim % 2:
            raise ValueError(f"step_embed_dim must be even and >= 2, got {self.step_embed_dim}")
        if self.train_steps < 1:
            raise ValueError(f"train_steps must be >= 1, got {self.train_steps}")
        if not 1 <= self.inference_steps <= self.train_steps:
            raise ValueError(
                f"inference_steps must be in 1..train_steps={self.train_steps}, "
                f"got {self.inference_steps}"
            )
        if self.beta_schedule not in _SCHEDULES:
            raise ValueError(
                f"beta_schedule must be one of {_SCHEDULES}, got {self.beta_schedule!r}"
            )
        if self.clip_sample is not None and self.clip_sample <= 0:
            raise ValueError(f"clip_sample must be positive or None, got {self.clip_sample}")


_SCHEDULES = ("squaredcos_cap_v2", "linear")


# ------------------------------------------------------------------------------ scheduler
class NoiseScheduler:
    """DDPM forward process and deterministic (eta = 0) DDIM reverse steps."""

    def __init__(self, train_steps: int, schedule: str = "squaredcos_cap_v2") -> None:
        if train_steps < 1:
            raise ValueError(f"train_steps must be >= 1, got {train_steps}")
        self.train_steps = train_steps
        self.schedule = schedule
        # The product is taken in float64 so the cosine schedule's tiny tail keeps its precision;
        # it is stored in float32 so training (add_noise) and sampling see the same values.
        betas = _betas(train_steps, schedule)
        self.alphas_cumprod: Tensor = torch.cumprod(1.0 - betas, dim=0).to(torch.float32)

    def add_noise(self, x0: Tensor, noise: Tensor, k: Tensor) -> Tensor:
        """``x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) noise`` for per-sample steps ``k (B,)``."""
        if noise.shape != x0.shape:
            raise ValueError(f"noise: expected shape {tuple(x0.shape)}, got {tuple(noise.shape)}")
        if k.ndim != 1 or k.shape[0] != x0.shape[0]:
            raise ValueError(f"k: expected shape ({x0.shape[0]},), got {tuple(k.shape)}")
        abar = self.alphas_cumprod.to(x0.device, x0.dtype)[k.long().to(x0.device)]
        abar = abar.view(-1, *([1] * (x0.ndim - 1)))
        return abar.sqrt() * x0 + (1.0 - abar).sqrt() * noise

    def inference_timesteps(self, n: int) -> list[int]:
        """``n`` descending, unique steps ``(n-1)r, ..., r, 0`` with ``r = train_steps // n``.

        This is DDIM's usual "leading" spacing. It deliberately skips the last few training
        steps: there the capped cosine schedule has almost no signal left (``abar`` ~ 1e-7 at
        step 99 of 100), and recovering x0 from an epsilon estimate divides by ``sqrt(abar)``,
        so one imperfect prediction there would blow the sample up.
        """
        if not 1 <= n <= self.train_steps:
            raise ValueError(f"n must be in 1..{self.train_steps}, got {n}")
        ratio = self.train_steps // n
        return [i * ratio for i in reversed(range(n))]

    def ddim_step(
        self,
        eps: Tensor,
        k: int,
        k_prev: int | None,
        x: Tensor,
        clip_sample: float | None = None,
    ) -> Tensor:
        """One DDIM (eta = 0) step from ``x_k`` to ``x_{k_prev}``; ``k_prev=None`` returns x0."""
        abar = float(self.alphas_cumprod[k])
        abar_prev = 1.0 if k_prev is None else float(self.alphas_cumprod[k_prev])
        x0 = (x - math.sqrt(1.0 - abar) * eps) / math.sqrt(abar)
        if clip_sample is not None:
            x0 = x0.clamp(-clip_sample, clip_sample)
            # Keep eps consistent with the clipped x0, as the DDIM paper's sampler does.
            eps = (x - math.sqrt(abar) * x0) / math.sqrt(1.0 - abar)
        return math.sqrt(abar_prev) * x0 + math.sqrt(1.0 - abar_prev) * eps


def _betas(train_steps: int, schedule: str) -> Tensor:
    """Per-step noise variances (float64)."""
    if schedule == "linear":
        return torch.linspace(1e-4, 2e-2, train_steps, dtype=torch.float64)
    if schedule == "squaredcos_cap_v2":
        # Nichol & Dhariwal cosine schedule, betas capped at 0.999 to avoid a singular last step.
        def abar(s: float) -> float:
            return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

        betas = [
            min(1.0 - abar((i + 1) / train_steps) / abar(i / train_steps), 0.999)
            for i in range(train_steps)
        ]
        return torch.tensor(betas, dtype=torch.float64)
    raise ValueError(f"schedule must be one of {_SCHEDULES}, got {schedule!r}")


# ---------------------------------------------------------------------------------- U-Net
class _StepEmbedding(nn.Module):
    """Sinusoidal embedding of the diffusion step followed by a small MLP."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))

    def forward(self, k: Tensor) -> Tensor:
        half = self.dim // 2
        freqs = torch.exp(
            -math.log(10000.0)
            * torch.arange(half, device=k.device, dtype=torch.float32)
            / max(half - 1, 1)
        )
        angles = k.float()[:, None] * freqs[None, :]
        return self.mlp(torch.cat([angles.sin(), angles.cos()], dim=-1))


class _ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int) -> None:
        super().__init__(
            nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(math.gcd(8, out_ch), out_ch),
            nn.Mish(),
        )


class _FiLMResBlock(nn.Module):
    """Two conv blocks with a FiLM (per-channel scale and bias) from the condition between."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int) -> None:
        super().__init__()
        self.out_ch = out_ch
        self.block1 = _ConvBlock(in_ch, out_ch, kernel_size)
        self.block2 = _ConvBlock(out_ch, out_ch, kernel_size)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.skip = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        h = self.block1(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.block2(scale * h + bias)
        return h + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """FiLM-conditioned 1D U-Net over ``(B, t, d)`` sequences.

    Each level has two residual blocks; levels are separated by a stride-2 downsample (none
    after the deepest), so ``t`` must be divisible by ``2 ** (len(down_dims) - 1)``. Every
    level's output is a skip connection into the matching up level.
    """

    def __init__(
        self,
        input_dim: int,
        cond_dim: int,
        down_dims: tuple[int, ...],
        kernel_size: int,
        step_embed_dim: int,
    ) -> None:
        super().__init__()
        if not down_dims:
            raise ValueError("down_dims must not be empty")
        self.input_dim = input_dim
        self.cond_dim = cond_dim
        self.down_dims = tuple(down_dims)
        self.step_embed = _StepEmbedding(step_embed_dim)
        film_dim = step_embed_dim + cond_dim
        dims = (input_dim, *down_dims)
        levels = len(down_dims)

        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        for i in range(levels):
            self.down.append(
                nn.ModuleList(
                    [
                        _FiLMResBlock(dims[i], dims[i + 1], film_dim, kernel_size),
                        _FiLMResBlock(dims[i + 1], dims[i + 1], film_dim, kernel_size),
                    ]
                )
            )
            last = i == levels - 1
            self.downsample.append(
                nn.Identity() if last else nn.Conv1d(dims[i + 1], dims[i + 1], 3, 2, 1)
            )

        deepest = down_dims[-1]
        self.mid = nn.ModuleList(
            [_FiLMResBlock(deepest, deepest, film_dim, kernel_size) for _ in range(2)]
        )

        # Up level i (deepest first) upsamples unless it is the deepest, concatenates skip i.
        self.upsample = nn.ModuleList()
        self.up = nn.ModuleList()
        for i in reversed(range(levels)):
            below = down_dims[i + 1] if i < levels - 1 else deepest
            self.upsample.append(
                nn.Identity() if i == levels - 1 else nn.ConvTranspose1d(below, below, 4, 2, 1)
            )
            self.up.append(
                nn.ModuleList(
                    [
                        _FiLMResBlock(below + down_dims[i], down_dims[i], film_dim, kernel_size),
                        _FiLMResBlock(down_dims[i], down_dims[i], film_dim, kernel_size),
                    ]
                )
            )
        self.final = nn.Sequential(
            _ConvBlock(down_dims[0], down_dims[0], kernel_size),
            nn.Conv1d(down_dims[0], input_dim, 1),
        )

    def forward(self, x: Tensor, k: Tensor, cond: Tensor) -> Tensor:
        """Predict noise for ``x (B, t, d)`` at steps ``k (B,)`` given ``cond (B, C)``."""
        if x.ndim != 3 or x.shape[-1] != self.input_dim:
            raise ValueError(f"x: expected shape (B, t, {self.input_dim}), got {tuple(x.shape)}")
        batch, steps = x.shape[0], x.shape[1]
        factor = 2 ** (len(self.down_dims) - 1)
        if steps % factor:
            raise ValueError(f"x: sequence length must be divisible by {factor}, got {steps}")
        if cond.shape != (batch, self.cond_dim):
            raise ValueError(
                f"cond: expected shape ({batch}, {self.cond_dim}), got {tuple(cond.shape)}"
            )
        k = torch.as_tensor(k, device=x.device)
        if k.ndim == 0:
            k = k.expand(batch)
        if k.shape != (batch,):
            raise ValueError(f"k: expected shape ({batch},), got {tuple(k.shape)}")

        film = torch.cat([self.step_embed(k).to(x.dtype), cond.to(x.dtype)], dim=-1)
        h = x.transpose(1, 2)
        skips: list[Tensor] = []
        for pair, down in zip(self.down, self.downsample, strict=True):
            res1, res2 = cast(nn.ModuleList, pair)  # the level's two _FiLMResBlock
            h = res2(res1(h, film), film)
            skips.append(h)
            h = down(h)
        for res in self.mid:
            h = res(h, film)
        for pair, up in zip(self.up, self.upsample, strict=True):
            res1, res2 = cast(nn.ModuleList, pair)
            h = torch.cat([up(h), skips.pop()], dim=1)
            h = res2(res1(h, film), film)
        return self.final(h).transpose(1, 2)


# ------------------------------------------------------------------------ latent diffusion
class LatentDiffusion(nn.Module):
    """Conditional denoiser plus its noise schedule: the trainable slow policy."""

    def __init__(self, config: DiffusionConfig) -> None:
        super().__init__()
        self.config = config
        self.scheduler = NoiseScheduler(config.train_steps, config.beta_schedule)
        self.model = ConditionalUnet1D(
            input_dim=config.latent_dim,
            cond_dim=config.cond_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            step_embed_dim=config.step_embed_dim,
        )

    def loss(self, z0: Tensor, cond: Tensor) -> Tensor:
        """Epsilon-prediction MSE at diffusion steps drawn uniformly from ``0..train_steps-1``."""
        return self.loss_per_sample(z0, cond).mean()

    def loss_per_sample(self, z0: Tensor, cond: Tensor, noise: Tensor | None = None,
                        k: Tensor | None = None) -> Tensor:
        """:meth:`loss` per chunk ``(B,)``; ``noise`` ``(B, t, d)`` and the steps ``k``
        ``(B,)`` are drawn here when None (a distributed run draws them for the whole batch)."""
        c = self.config
        if z0.ndim != 3 or z0.shape[1:] != (c.latent_steps, c.latent_dim):
            raise ValueError(
                f"z0: expected shape (B, {c.latent_steps}, {c.latent_dim}), got {tuple(z0.shape)}"
            )
        if noise is None:
            noise = torch.randn_like(z0)
        if k is None:
            k = torch.randint(0, c.train_steps, (z0.shape[0],), device=z0.device)
        noisy = self.scheduler.add_noise(z0, noise, k)
        return (self.model(noisy, k, cond) - noise).square().mean(dim=(1, 2))

    @torch.no_grad()
    def sample(self, cond: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Draw latent chunks ``(B, t, d)`` for ``cond (B, C)`` with ``inference_steps`` DDIM."""
        c = self.config
        if cond.ndim != 2 or cond.shape[1] != c.cond_dim:
            raise ValueError(f"cond: expected shape (B, {c.cond_dim}), got {tuple(cond.shape)}")
        batch = cond.shape[0]
        x = torch.randn(
            (batch, c.latent_steps, c.latent_dim),
            generator=generator,
            device=cond.device,
            dtype=cond.dtype,
        )
        steps = self.scheduler.inference_timesteps(c.inference_steps)
        for i, k in enumerate(steps):
            k_prev = steps[i + 1] if i + 1 < len(steps) else None
            k_batch = torch.full((batch,), k, device=cond.device, dtype=torch.long)
            eps = self.model(x, k_batch, cond)
            x = self.scheduler.ddim_step(eps, k, k_prev, x, clip_sample=c.clip_sample)
        return x
