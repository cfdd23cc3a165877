"""Asymmetric Tokenizer (AT): the fast half of Reactive Diffusion Policy.

A 1D-CNN encoder compresses an action chunk ``(B, T, D)`` into a latent chunk ``(B, t, d)``
(``t = T / downsample``) that the slow latent diffusion policy learns to predict. A GRU decoder
turns the latent chunk back into actions while reading the high-rate tactile/force feedback
``(B, T, Df)``. The asymmetry is the point: the encoder never sees feedback, the decoder does,
so at run time the fast loop can react to the newest tactile reading between slow predictions.

The decoder's latent path (1x1 conv, repeat to ``T``, k=3 conv) is non-causal in time, but it
only looks at the latent, which is fixed for the whole chunk. Feedback enters only through the
GRU, which is causal, so action ``j`` depends on feedback rows ``0..j`` and nothing later; that
is what lets :meth:`AsymmetricTokenizer.step` reproduce :meth:`AsymmetricTokenizer.decode`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

__all__ = ["AsymmetricTokenizer", "DecoderState", "TokenizerConfig"]


@dataclass(frozen=True)
class TokenizerConfig:
    """Sizes of the tokenizer. ``horizon`` is the action chunk length ``T``."""

    action_dim: int
    feedback_dim: int
    horizon: int = 32
    downsample: int = 4
    hidden_dim: int = 32
    latent_dim: int = 8
    kl_weight: float = 1e-6

    def __post_init__(self) -> None:
        if self.action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {self.action_dim}")
        if self.feedback_dim < 0:
            raise ValueError(f"feedback_dim must be >= 0, got {self.feedback_dim}")
        if self.hidden_dim < 1 or self.latent_dim < 1:
            raise ValueError(
                f"hidden_dim and latent_dim must be >= 1, got {self.hidden_dim}, {self.latent_dim}"
            )
        if self.downsample < 1 or self.downsample & (self.downsample - 1):
            raise ValueError(
                f"downsample must be a power of two (1, 2, 4, ...), got {self.downsample}"
            )
        if self.horizon < 1 or self.horizon % self.downsample:
            raise ValueError(
                f"horizon must be a positive multiple of downsample={self.downsample}, "
                f"got {self.horizon}"
            )
        if self.kl_weight < 0:
            raise ValueError(f"kl_weight must be >= 0, got {self.kl_weight}")

    @property
    def latent_steps(self) -> int:
        """Length ``t`` of the latent chunk."""
        return self.horizon // self.downsample


@dataclass
class DecoderState:
    """What the fast policy carries between control steps of one latent chunk."""

    latent_seq: Tensor  # (B, T, hidden): upsampled latent features, computed once per chunk
    hidden: Tensor  # (1, B, hidden): GRU hidden state after ``step`` actions
    step: int  # index of the next action to produce


class AsymmetricTokenizer(nn.Module):
    """VAE-style action tokenizer: CNN encoder on actions, causal GRU decoder with feedback."""

    def __init__(self, config: TokenizerConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        hidden = c.hidden_dim

        layers: list[nn.Module] = [nn.Conv1d(c.action_dim, hidden, 3, padding=1), nn.Mish()]
        for _ in range(c.downsample.bit_length() - 1):  # log2(downsample) stride-2 halvings
            layers += [nn.Conv1d(hidden, hidden, 3, stride=2, padding=1), nn.Mish()]
        layers.append(nn.Conv1d(hidden, 2 * c.latent_dim, 1))
        self.encoder = nn.Sequential(*layers)

        self.latent_in = nn.Conv1d(c.latent_dim, hidden, 1)
        self.latent_mix = nn.Sequential(nn.Conv1d(hidden, hidden, 3, padding=1), nn.Mish())
        self.gru = nn.GRU(hidden + c.feedback_dim, hidden, num_layers=1, batch_first=True)
        self.head = nn.Linear(hidden, c.action_dim)

    # ----------------------------------------------------------------- encoder
    def encode(self, actions: Tensor) -> tuple[Tensor, Tensor]:
        """Action chunk ``(B, T, D)`` -> posterior ``mean, logvar`` each ``(B, t, d)``."""
        c = self.config
        _check_shape("actions", actions, (None, c.horizon, c.action_dim))
        stats = self.encoder(actions.transpose(1, 2)).transpose(1, 2)
        mean, logvar = stats.chunk(2, dim=-1)
        return mean, logvar.clamp(-30.0, 20.0)

    # ----------------------------------------------------------------- decoder
    def decode(self, latent: Tensor, feedback: Tensor | None) -> Tensor:
        """Latent ``(B, t, d)`` plus feedback ``(B, T, Df)`` -> actions ``(B, T, D)``."""
        latent_seq = self._latent_features(latent)
        gru_in = self._gru_input(latent_seq, feedback, (latent.shape[0], self.config.horizon))
        out, _ = self.gru(gru_in, self._initial_hidden(latent_seq))
        return self.head(out)

    def start(self, latent: Tensor) -> DecoderState:
        """Begin stepping a new latent chunk ``(B, t, d)`` one action at a time."""
        latent_seq = self._latent_features(latent)
        return DecoderState(latent_seq=latent_seq, hidden=self._initial_hidden(latent_seq), step=0)

    def step(self, state: DecoderState, feedback: Tensor | None) -> tuple[Tensor, DecoderState]:
        """Produce action ``state.step`` ``(B, D)`` from the current feedback row ``(B, Df)``.

        Fed the same feedback rows in order, the actions equal ``decode(latent, feedback)[:, j]``.
        """
        c = self.config
        if not 0 <= state.step < c.horizon:
            raise IndexError(f"decoder step {state.step} is outside the horizon 0..{c.horizon - 1}")
        batch = state.latent_seq.shape[0]
        row = state.latent_seq[:, state.step : state.step + 1]
        if feedback is not None:
            _check_shape("feedback", feedback, (batch, c.feedback_dim))
            feedback = feedback.unsqueeze(1)
        gru_in = self._gru_input(row, feedback, (batch, 1))
        out, hidden = self.gru(gru_in, state.hidden)
        action = self.head(out[:, 0])
        return action, DecoderState(latent_seq=state.latent_seq, hidden=hidden, step=state.step + 1)

    # -------------------------------------------------------------------- loss
    def loss(self, actions: Tensor, feedback: Tensor | None) -> dict[str, Tensor]:
        """L1 reconstruction plus ``kl_weight`` times KL to N(0, I).

        Samples the latent in training mode and uses the posterior mean in eval mode, so
        validation numbers are deterministic. Both terms are means per element, which keeps
        ``kl_weight`` independent of chunk and batch size.
        """
        return {k: v.mean() for k, v in self.loss_per_sample(actions, feedback).items()}

    def loss_per_sample(self, actions: Tensor, feedback: Tensor | None,
                        eps: Tensor | None = None) -> dict[str, Tensor]:
        """:meth:`loss` per chunk, ``(B,)`` each; ``eps`` is the latent sampling noise
        ``(B, t, d)`` (drawn here when None), so a distributed run can draw it for the
        whole batch and give each process its part."""
        mean, logvar = self.encode(actions)
        latent = mean
        if self.training:
            noise = torch.randn_like(mean) if eps is None else eps
            latent = mean + torch.exp(0.5 * logvar) * noise
        recon = self.decode(latent, feedback)
        l1 = (recon - actions).abs().mean(dim=(1, 2))
        kl = 0.5 * (mean.square() + logvar.exp() - 1.0 - logvar).mean(dim=(1, 2))
        return {"loss": l1 + self.config.kl_weight * kl, "l1": l1, "kl": kl}

    # ----------------------------------------------------------------- helpers
    def _latent_features(self, latent: Tensor) -> Tensor:
        """``(B, t, d)`` -> ``(B, T, hidden)``: each latent step covers ``downsample`` actions."""
        c = self.config
        _check_shape("latent", latent, (None, c.latent_steps, c.latent_dim))
        h = self.latent_in(latent.transpose(1, 2))
        h = torch.repeat_interleave(h, c.downsample, dim=-1)
        return self.latent_mix(h).transpose(1, 2)

    def _initial_hidden(self, latent_seq: Tensor) -> Tensor:
        """Zero GRU state: everything chunk-specific already arrives through ``latent_seq``."""
        return latent_seq.new_zeros(1, latent_seq.shape[0], self.config.hidden_dim)

    def _gru_input(
        self, latent_seq: Tensor, feedback: Tensor | None, batch_steps: tuple[int, int]
    ) -> Tensor:
        """Concatenate feedback onto the latent features, checking it fits ``(B, steps, Df)``."""
        df = self.config.feedback_dim
        if df == 0:
            if feedback is not None and feedback.shape[-1] != 0:
                raise ValueError(
                    f"feedback_dim is 0, so feedback must be None or empty, "
                    f"got shape {tuple(feedback.shape)}"
                )
            return latent_seq
        if feedback is None:
            raise ValueError(f"feedback_dim is {df}, so feedback is required, got None")
        _check_shape("feedback", feedback, (*batch_steps, df))
        return torch.cat([latent_seq, feedback.to(latent_seq.dtype)], dim=-1)


def _check_shape(name: str, tensor: Tensor, expected: tuple[int | None, ...]) -> None:
    """Raise ValueError naming expected vs actual shape; ``None`` accepts any size there."""
    shape = tuple(tensor.shape)
    if len(shape) != len(expected) or any(
        e is not None and e != s for e, s in zip(expected, shape, strict=False)
    ):
        want = "(" + ", ".join("B" if e is None else str(e) for e in expected) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {shape}")
