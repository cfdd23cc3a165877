"""The two RDP model modules: the asymmetric tokenizer (fast) and latent diffusion (slow)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
import torch

from tactar.policy._diffusion import (
    ConditionalUnet1D,
    DiffusionConfig,
    LatentDiffusion,
    NoiseScheduler,
)
from tactar.policy._tokenizer import AsymmetricTokenizer, DecoderState, TokenizerConfig


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """These models are tiny: on a shared 2-core box extra intra-op threads only oversubscribe."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)


def _tokenizer(**overrides: int) -> AsymmetricTokenizer:
    fields = {"action_dim": 3, "feedback_dim": 2, "horizon": 16, "downsample": 4}
    fields.update(overrides)
    return AsymmetricTokenizer(TokenizerConfig(**fields))


def _trajectories(n: int, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Smooth random 2D trajectories plus an offset set by a per-step 1D feedback signal.

    The feedback changes every step, far faster than a 4x-downsampled latent can follow, so
    a decoder can only reproduce the offset by reading the feedback.
    """
    t = torch.arange(horizon, dtype=torch.float32)[None, :, None] / horizon
    amplitude = torch.rand(n, 1, 2) * 0.8 + 0.2
    frequency = torch.rand(n, 1, 2) + 0.5
    phase = torch.rand(n, 1, 2) * 2 * math.pi
    base = amplitude * torch.sin(2 * math.pi * frequency * t + phase)
    feedback = torch.randn(n, horizon, 1)
    actions = base + 0.5 * feedback * torch.tensor([1.0, -1.0])
    return actions, feedback


# ------------------------------------------------------------------------------ tokenizer
@pytest.mark.parametrize("downsample", [1, 2, 4, 8])
def test_tokenizer_shapes(downsample: int) -> None:
    tok = _tokenizer(downsample=downsample, latent_dim=5)
    actions, feedback = torch.randn(4, 16, 3), torch.randn(4, 16, 2)
    mean, logvar = tok.encode(actions)
    assert tok.config.latent_steps == 16 // downsample
    assert mean.shape == logvar.shape == (4, 16 // downsample, 5)
    assert tok.decode(mean, feedback).shape == (4, 16, 3)
    out = tok.loss(actions, feedback)
    assert set(out) == {"loss", "l1", "kl"}
    assert all(v.ndim == 0 and torch.isfinite(v) for v in out.values())
    assert torch.allclose(out["loss"], out["l1"] + tok.config.kl_weight * out["kl"])


def test_tokenizer_without_feedback() -> None:
    tok = _tokenizer(feedback_dim=0)
    mean, _ = tok.encode(torch.randn(2, 16, 3))
    decoded = tok.decode(mean, None)
    assert decoded.shape == (2, 16, 3)
    assert torch.allclose(tok.decode(mean, torch.zeros(2, 16, 0)), decoded)
    state = tok.start(mean)
    action, state = tok.step(state, None)
    assert torch.allclose(action, decoded[:, 0], atol=1e-5)


@pytest.mark.parametrize("feedback_dim", [0, 2])
def test_step_reproduces_decode(feedback_dim: int) -> None:
    tok = _tokenizer(feedback_dim=feedback_dim)
    latent = torch.randn(3, 4, tok.config.latent_dim)
    feedback = torch.randn(3, 16, 2) if feedback_dim else None
    with torch.no_grad():
        expected = tok.decode(latent, feedback)
        state = tok.start(latent)
        assert isinstance(state, DecoderState) and state.step == 0
        stepped = []
        for j in range(16):
            action, state = tok.step(state, None if feedback is None else feedback[:, j])
            assert state.step == j + 1
            stepped.append(action)
    assert torch.allclose(torch.stack(stepped, dim=1), expected, atol=1e-5, rtol=0)


def test_decoder_is_causal_in_feedback() -> None:
    tok = _tokenizer()
    latent = torch.randn(2, 4, tok.config.latent_dim)
    feedback = torch.randn(2, 16, 2)
    with torch.no_grad():
        before = tok.decode(latent, feedback)
        for j in (0, 5, 15):
            changed = feedback.clone()
            changed[:, j] += 3.0
            after = tok.decode(latent, changed)
            assert torch.allclose(after[:, :j], before[:, :j], atol=1e-6, rtol=0)
            assert (after[:, j:] - before[:, j:]).abs().max() > 1e-3


def test_loss_samples_in_train_mode_and_uses_mean_in_eval() -> None:
    tok = _tokenizer()
    actions, feedback = torch.randn(4, 16, 3), torch.randn(4, 16, 2)
    tok.eval()
    assert torch.equal(tok.loss(actions, feedback)["l1"], tok.loss(actions, feedback)["l1"])
    tok.train()
    assert not torch.equal(tok.loss(actions, feedback)["l1"], tok.loss(actions, feedback)["l1"])


def test_training_reduces_l1_and_decoder_uses_feedback() -> None:
    actions, feedback = _trajectories(64, 16)
    tok = AsymmetricTokenizer(
        TokenizerConfig(action_dim=2, feedback_dim=1, horizon=16, downsample=4, latent_dim=4)
    )
    optimizer = torch.optim.Adam(tok.parameters(), lr=1e-3)
    tok.eval()
    with torch.no_grad():
        initial = tok.loss(actions, feedback)["l1"].item()
    tok.train()
    for _ in range(300):
        loss = tok.loss(actions, feedback)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    tok.eval()
    with torch.no_grad():
        trained = tok.loss(actions, feedback)["l1"].item()
        shuffled = tok.loss(actions, feedback.roll(1, dims=0))["l1"].item()
    assert trained < initial / 5, (initial, trained)
    assert shuffled > 3 * trained, (trained, shuffled)


def test_bad_shapes_raise_value_error() -> None:
    tok = _tokenizer()
    d = tok.config.latent_dim
    good_latent, good_feedback = torch.randn(2, 4, d), torch.randn(2, 16, 2)
    bad_calls = [
        lambda: tok.encode(torch.randn(2, 16, 4)),  # action_dim
        lambda: tok.encode(torch.randn(2, 15, 3)),  # horizon
        lambda: tok.encode(torch.randn(16, 3)),  # no batch axis
        lambda: tok.decode(torch.randn(2, 5, d), good_feedback),  # latent steps
        lambda: tok.decode(torch.randn(2, 4, d + 1), good_feedback),  # latent dim
        lambda: tok.decode(good_latent, torch.randn(2, 16, 3)),  # feedback dim
        lambda: tok.decode(good_latent, torch.randn(2, 12, 2)),  # feedback steps
        lambda: tok.decode(good_latent, torch.randn(3, 16, 2)),  # feedback batch
        lambda: tok.decode(good_latent, None),  # feedback required
        lambda: tok.loss(torch.randn(2, 16, 3), torch.randn(2, 16, 1)),
        lambda: tok.step(tok.start(good_latent), torch.randn(2, 16, 2)),  # a chunk, not a row
        lambda: tok.step(tok.start(good_latent), torch.randn(2, 3)),
        lambda: _tokenizer(feedback_dim=0).decode(good_latent, good_feedback),
    ]
    for call in bad_calls:
        with pytest.raises(ValueError, match=r"expected|feedback"):
            call()


@pytest.mark.parametrize(
    "fields",
    [
        {"horizon": 30, "downsample": 4},
        {"horizon": 16, "downsample": 3},
        {"horizon": 16, "downsample": 0},
        {"feedback_dim": -1},
    ],
)
def test_bad_config_raises_value_error(fields: dict[str, int]) -> None:
    with pytest.raises(ValueError):
        TokenizerConfig(**{"action_dim": 3, "feedback_dim": 2, **fields})


def test_stepping_past_horizon_raises_index_error() -> None:
    tok = _tokenizer()
    state = tok.start(torch.randn(1, 4, tok.config.latent_dim))
    for _ in range(16):
        _, state = tok.step(state, torch.randn(1, 2))
    with pytest.raises(IndexError):
        tok.step(state, torch.randn(1, 2))


# ------------------------------------------------------------------------------ scheduler
def _reference_alphas_cumprod(train_steps: int, schedule: str) -> torch.Tensor:
    """Independent closed forms: the cosine product telescopes to f(k+1) / f(0)."""
    k = torch.arange(train_steps, dtype=torch.float64)
    if schedule == "linear":
        return torch.cumprod(1 - torch.linspace(1e-4, 0.02, train_steps, dtype=torch.float64), 0)

    def f(s: torch.Tensor) -> torch.Tensor:
        return torch.cos((s / train_steps + 0.008) / 1.008 * math.pi / 2) ** 2

    return f(k + 1) / f(torch.zeros(()))


@pytest.mark.parametrize("schedule", ["squaredcos_cap_v2", "linear"])
def test_alphas_cumprod_and_add_noise_match_closed_form(schedule: str) -> None:
    scheduler = NoiseScheduler(100, schedule)
    abar = scheduler.alphas_cumprod
    assert abar.shape == (100,)
    assert bool((abar[1:] < abar[:-1]).all()) and 0 < abar[-1] < abar[0] < 1
    reference = _reference_alphas_cumprod(100, schedule)
    # The cosine schedule's last beta is capped at 0.999, so only compare the steps before it.
    assert torch.allclose(abar[:99].double(), reference[:99], rtol=1e-5, atol=1e-9)

    x0, noise = torch.randn(5, 8, 4), torch.randn(5, 8, 4)
    k = torch.tensor([0, 10, 50, 90, 99])
    noisy = scheduler.add_noise(x0, noise, k)
    for i, step in enumerate(k.tolist()):
        a = float(abar[step])
        assert torch.allclose(noisy[i], math.sqrt(a) * x0[i] + math.sqrt(1 - a) * noise[i])


@pytest.mark.parametrize("schedule", ["squaredcos_cap_v2", "linear"])
@pytest.mark.parametrize("n", [1, 8, 100])
def test_ddim_with_oracle_epsilon_recovers_x0(schedule: str, n: int) -> None:
    scheduler = NoiseScheduler(100, schedule)
    x0 = torch.randn(3, 8, 4)
    x = torch.randn(3, 8, 4)
    steps = scheduler.inference_timesteps(n)
    for i, k in enumerate(steps):
        a = float(scheduler.alphas_cumprod[k])
        eps = (x - math.sqrt(a) * x0) / math.sqrt(1 - a)
        x = scheduler.ddim_step(eps, k, steps[i + 1] if i + 1 < n else None, x)
    assert torch.allclose(x, x0, atol=1e-4, rtol=0)


def test_ddim_clip_sample_bounds_the_result() -> None:
    scheduler = NoiseScheduler(100)
    x0 = 3 * torch.randn(2, 8, 4)
    x = torch.randn(2, 8, 4)
    steps = scheduler.inference_timesteps(8)
    for i, k in enumerate(steps):
        a = float(scheduler.alphas_cumprod[k])
        eps = (x - math.sqrt(a) * x0) / math.sqrt(1 - a)
        x = scheduler.ddim_step(eps, k, steps[i + 1] if i < 7 else None, x, clip_sample=1.0)
    assert x.abs().max() <= 1.0 + 1e-6
    assert torch.allclose(x, x0.clamp(-1, 1), atol=1e-4)


@pytest.mark.parametrize("n", [1, 3, 8, 100])
def test_inference_timesteps(n: int) -> None:
    steps = NoiseScheduler(100).inference_timesteps(n)
    assert len(steps) == n == len(set(steps))
    assert steps == sorted(steps, reverse=True)
    assert steps[-1] == 0 and steps[0] < 100
    assert all(isinstance(k, int) for k in steps)


def test_inference_timesteps_rejects_bad_counts() -> None:
    for n in (0, 101):
        with pytest.raises(ValueError):
            NoiseScheduler(100).inference_timesteps(n)


# ---------------------------------------------------------------------------------- U-Net
@pytest.mark.parametrize("steps", [8, 16])
@pytest.mark.parametrize("down_dims", [(32, 64), (16, 24, 40)])
def test_unet_output_shape_matches_input(steps: int, down_dims: tuple[int, ...]) -> None:
    unet = ConditionalUnet1D(4, 6, down_dims, kernel_size=3, step_embed_dim=16)
    x = torch.randn(2, steps, 4)
    assert unet(x, torch.tensor([3, 70]), torch.randn(2, 6)).shape == x.shape
    assert unet(x, torch.tensor([3.0, 70.0]), torch.randn(2, 6)).shape == x.shape


def test_unet_output_depends_on_cond_and_step() -> None:
    unet = ConditionalUnet1D(4, 6, (32, 64), kernel_size=3, step_embed_dim=16)
    x, k = torch.randn(2, 8, 4), torch.tensor([10, 10])
    with torch.no_grad():
        base = unet(x, k, torch.zeros(2, 6))
        other_cond = unet(x, k, torch.ones(2, 6))
        other_step = unet(x, torch.tensor([60, 60]), torch.zeros(2, 6))
    assert (base - other_cond).abs().mean() > 1e-3
    assert (base - other_step).abs().mean() > 1e-3


def test_unet_rejects_bad_shapes() -> None:
    unet = ConditionalUnet1D(4, 6, (16, 24, 40), kernel_size=3, step_embed_dim=16)
    with pytest.raises(ValueError, match="divisible"):
        unet(torch.randn(2, 6, 4), torch.tensor([1, 2]), torch.randn(2, 6))
    with pytest.raises(ValueError, match="cond"):
        unet(torch.randn(2, 8, 4), torch.tensor([1, 2]), torch.randn(2, 5))
    with pytest.raises(ValueError, match="x"):
        unet(torch.randn(2, 8, 3), torch.tensor([1, 2]), torch.randn(2, 6))


# ------------------------------------------------------------------------ latent diffusion
def _tiny_diffusion() -> LatentDiffusion:
    return LatentDiffusion(
        DiffusionConfig(
            latent_steps=8, latent_dim=4, cond_dim=4, down_dims=(32, 64), step_embed_dim=32
        )
    )


def test_latent_diffusion_learns_cond_to_latent_map() -> None:
    model = _tiny_diffusion()
    conds = torch.eye(4)[:2]
    t = torch.linspace(0, 1, 8)[:, None]
    phase = torch.arange(4)
    targets = torch.stack([torch.sin(3 * t + phase), -torch.cos(2 * t + phase)])
    which = torch.arange(32) % 2
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(400):
        loss = model.loss(targets[which], conds[which])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    first, last = sum(losses[:20]) / 20, sum(losses[-20:]) / 20
    assert last < 0.25 * first, (first, last)

    # Judge the average over many samples: with 8 DDIM steps a briefly trained model still
    # leaves a tail of individual samples well off target.
    samples = model.sample(conds.repeat(16, 1), generator=torch.Generator().manual_seed(1))
    assert samples.shape == (32, 8, 4)
    for c in range(2):
        own = samples[c::2]
        own_error = (own - targets[c]).abs().mean().item()
        other_error = (own - targets[1 - c]).abs().mean().item()
        assert own_error < 0.3, (c, own_error)
        assert other_error > 2 * own_error, (c, own_error, other_error)
    assert (samples[0::2].mean(0) - samples[1::2].mean(0)).abs().mean() > 0.5


def test_sample_is_deterministic_with_a_seeded_generator() -> None:
    model = _tiny_diffusion()
    cond = torch.randn(3, 4)
    first = model.sample(cond, generator=torch.Generator().manual_seed(7))
    again = model.sample(cond, generator=torch.Generator().manual_seed(7))
    other = model.sample(cond, generator=torch.Generator().manual_seed(8))
    assert first.shape == (3, 8, 4) and first.dtype == torch.float32
    assert torch.equal(first, again)
    assert not torch.allclose(first, other)


def test_latent_diffusion_rejects_bad_input() -> None:
    model = _tiny_diffusion()
    with pytest.raises(ValueError, match="z0"):
        model.loss(torch.randn(2, 4, 4), torch.randn(2, 4))
    with pytest.raises(ValueError, match="cond"):
        model.sample(torch.randn(2, 5))
    with pytest.raises(ValueError):
        DiffusionConfig(latent_steps=6, latent_dim=4, cond_dim=4, down_dims=(8, 16, 32))
    with pytest.raises(ValueError):
        DiffusionConfig(latent_steps=8, latent_dim=4, cond_dim=4, beta_schedule="cubic")
    with pytest.raises(ValueError):
        DiffusionConfig(latent_steps=8, latent_dim=4, cond_dim=4, inference_steps=200)


def test_the_training_update_over_all_tensors_at_once_is_the_one_at_a_time_update() -> None:
    """`tactar train` steps AdamW and the EMA over every tensor in one call (faster on a
    CPU); the weights must be those of the plain per-tensor update, bit for bit, so that a
    training's figures reproduce."""
    from tactar.policy._train import _adamw, _ema_update

    nets = [ConditionalUnet1D(2, 3, (8, 16), kernel_size=3, step_embed_dim=8) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    opts = [_adamw(nets[0].parameters(), 1e-3, 1e-2),
            torch.optim.AdamW(nets[1].parameters(), lr=1e-3, weight_decay=1e-2, foreach=False)]
    averages = [{k: v.clone() for k, v in net.state_dict().items()} for net in nets]
    x, k, cond = torch.randn(4, 8, 2), torch.randint(0, 100, (4,)), torch.randn(4, 3)
    for _ in range(5):
        for net, opt, avg in zip(nets, opts, averages, strict=True):
            opt.zero_grad()
            net(x, k, cond).square().mean().backward()
            opt.step()
            if avg is averages[0]:
                _ema_update(avg, net.state_dict(), 0.9)
            else:  # the EMA's formula, one tensor at a time
                for name, v in net.state_dict().items():
                    avg[name].mul_(0.9).add_(v, alpha=0.1)
    for name, v in nets[0].state_dict().items():
        assert torch.equal(v, nets[1].state_dict()[name]), name
        assert torch.equal(averages[0][name], averages[1][name]), name
    moved = max((averages[0][n] - v).abs().max().item() for n, v in nets[0].state_dict().items())
    assert moved > 0  # the average lags the weights: it was updated, not copied
