"""Which way a trained fast policy answers its feedback (the copycat check).

The asymmetric tokenizer's decoder learns to rebuild demonstrated action chunks from a latent
and the feedback read at each step. In demonstrations the feedback is mostly an effect of the
actions (the arm moved in, so the force rose), and a decoder can learn it that way round:
then a force that drops because the object moved away reads as "the arm is moving out", and
the decoder moves the arm out further, where a reactive policy presses on to find the surface
again. This probe measures it offline: in-contact windows of a dataset go through the
tokenizer with their feedback moved towards its no-contact value, and the decoded targets'
motion along the contact force is the answer (> 0: the policy retracts when contact is lost).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from tactar.errors import InputError
from tactar.policy._data import (
    ReplayData,
    Windows,
    WindowSpec,
    chunk_rows,
    load_replay,
    raw_windows,
)
from tactar.policy._policy import ModelConfig, PolicyMeta, load_checkpoint
from tactar.policy._tokenizer import AsymmetricTokenizer
from tactar.schema import Key, dataset_key, parse_dataset_key

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FeedbackResponse:
    """Mean motion of the decoded targets along the contact force, per feedback scale and step.

    Attributes:
        windows: in-contact windows probed (the force above ``contact_n`` at every step).
        contact_n: the force that counts as contact (N).
        scales: 0 is the no-contact feedback (zero wrench, the unloaded gel's embedding), 1
            the recorded one; in between and beyond, the feedback moved along that line.
        steps: action steps of the chunk that are reported.
        along_mm: (scales, steps) mean target displacement against the recorded feedback's
            decoding, along the unit contact force (the surface's push on the tool), mm:
            > 0 moves off the surface, < 0 into it.
        p10_mm / p90_mm: the same, 10th and 90th percentile over the windows.
    """

    windows: int
    contact_n: float
    scales: tuple[float, ...]
    steps: tuple[int, ...]
    along_mm: Array
    p10_mm: Array
    p90_mm: Array

    @property
    def lost_contact_mm(self) -> float:
        """Target motion along the contact force at the last reported step when the feedback
        is that of no contact (> 0: the policy retracts when it loses contact)."""
        return float(self.along_mm[self.scales.index(0.0), -1])

    def to_dict(self) -> dict[str, Any]:
        return {"windows": self.windows, "contact_n": self.contact_n,
                "scales": list(self.scales), "steps": list(self.steps),
                "along_mm": self.along_mm.round(3).tolist(),
                "p10_mm": self.p10_mm.round(3).tolist(), "p90_mm": self.p90_mm.round(3).tolist()}


def no_contact_feedback(meta: PolicyMeta) -> NDArray[np.float32]:
    """The fast policy's raw feedback row with nothing touching: a zero wrench, and for a gel
    the PCA embedding of zero marker flow."""
    parts = []
    for key in meta.features.feedback:
        parsed = parse_dataset_key(key)
        if parsed is not None and parsed.key is Key.MARKER_OFFSET_EMB:
            pca = meta.tactile_pca(parsed.name)
            parts.append(pca.transform(np.zeros((pca.marker_count, 2))))
        elif parsed is not None and parsed.key is Key.ROBOT_TCP_WRENCH:
            parts.append(np.zeros(6))
        else:
            raise InputError(f"feedback key {key!r}: no known no-contact value")
    return np.concatenate(parts).astype(np.float32)


def feedback_response(checkpoint: str | Path, dataset: str | Path, *, contact_n: float = 3.0,
                      scales: tuple[float, ...] = (0.0, 0.5, 1.5),
                      steps: tuple[int, ...] | None = None, max_windows: int = 512,
                      seed: int = 0) -> FeedbackResponse:
    """Probe ``checkpoint``'s fast policy on the in-contact windows of ``dataset`` (a zarr
    export with the keys it was trained on; its TCP wrench gives the contact force)."""
    model, meta = load_checkpoint(checkpoint)
    check_probeable(meta.model, meta.window, str(checkpoint))
    assert model.tokenizer is not None  # an RDP's, checked above
    replay = load_replay(dataset)
    force = window_force(replay, meta.features.arms[0], meta.window.horizon,
                         str(dataset))
    windows = raw_windows(replay, meta.features, meta.window)
    return tokenizer_response(model.tokenizer, meta, windows, force, contact_n=contact_n,
                              scales=scales, steps=steps, max_windows=max_windows, seed=seed,
                              source=str(dataset))


def check_probeable(model: ModelConfig, window: WindowSpec, what: str) -> None:
    """Stop unless the probe can read this policy: a decoder that reads feedback, and actions
    relative to the TCP."""
    if model.policy != "rdp":
        raise InputError(f"{what}: a Diffusion Policy has no fast policy to probe")
    if not model.uses_feedback:
        raise InputError(f"{what}: the tokenizer is symmetric; its decoder reads no feedback")
    if not window.relative or window.anchor is not None:
        raise InputError(f"{what}: the probe reads actions relative to the TCP (this "
                         "policy's are absolute or anchored at an object)")


def window_force(replay: ReplayData, arm: str, horizon: int,
                 source: str) -> NDArray[np.float64]:
    """(windows, horizon, 3) TCP force of ``arm`` at each window's action steps, the windows
    cut as :func:`raw_windows` cuts them (one per step of every episode)."""
    wrench_key = dataset_key(Key.ROBOT_TCP_WRENCH, arm)
    if wrench_key not in replay.data:
        raise InputError(f"{source}: no {wrench_key} (the contact force is taken from it)")
    out = []
    for sl in replay.episode_slices():
        n = sl.stop - sl.start
        if n < 1:
            continue
        rows = chunk_rows(n, horizon)
        out.append(np.asarray(replay.data[wrench_key][sl], np.float64)[rows][..., :3])
    return np.concatenate(out)


def in_contact_windows(force: NDArray[np.float64], contact_n: float) -> NDArray[np.int64]:
    """Windows whose force stays above ``contact_n`` through every action step."""
    return np.flatnonzero((np.linalg.norm(force, axis=2) > contact_n).all(axis=1))


def tokenizer_response(tokenizer: AsymmetricTokenizer, meta: PolicyMeta, windows: Windows,
                       force: NDArray[np.float64], *, contact_n: float = 3.0,
                       scales: tuple[float, ...] = (0.0, 0.5, 1.5),
                       steps: tuple[int, ...] | None = None, max_windows: int = 512,
                       seed: int = 0, source: str = "the dataset") -> FeedbackResponse:
    """The probe on a tokenizer in hand (``windows``: raw, as :func:`raw_windows` cuts them;
    ``force``: :func:`window_force`): what :func:`feedback_response` reads from a checkpoint,
    and what training reads to choose among tokenizer candidates."""
    if 0.0 not in scales:
        scales = (0.0, *scales)
    horizon = windows.actions.shape[1]
    steps = steps or (horizon // 4, horizon // 2, 3 * horizon // 4)
    if not all(0 <= k < horizon for k in steps):
        raise InputError(f"steps {steps} must be within the chunk's {horizon} actions")
    in_contact = in_contact_windows(force, contact_n)
    if len(in_contact) == 0:
        raise InputError(f"{source}: no window stays above {contact_n:g} N through its "
                         f"{horizon} steps")
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(in_contact, size=min(max_windows, len(in_contact)),
                              replace=False))
    f0 = force[pick, 0]
    # relative actions are in the frame of the TCP at the last observation: step 0's wrench
    unit = f0 / np.linalg.norm(f0, axis=1, keepdims=True)
    recorded = windows.feedback[pick]
    silent = no_contact_feedback(meta)
    device = next(tokenizer.parameters()).device
    was_training = tokenizer.training
    tokenizer.eval()
    with torch.no_grad():
        actions = torch.from_numpy(meta.action_norm(windows.actions[pick])).to(device)
        latent, _ = tokenizer.encode(actions)

        def decoded(feedback: NDArray[np.float32]) -> NDArray[np.float32]:
            fb = torch.from_numpy(meta.feedback_norm(feedback)).to(device)
            return meta.action_norm.inverse(tokenizer.decode(latent, fb).cpu().numpy())

        reference = decoded(recorded)
        along = np.zeros((len(scales), len(steps), len(pick)))
        for i, s in enumerate(scales):
            moved = decoded((silent + s * (recorded - silent)).astype(np.float32)) - reference
            for j, k in enumerate(steps):
                along[i, j] = np.einsum("bi,bi->b", moved[:, k, :3], unit) * 1e3
    tokenizer.train(was_training)
    return FeedbackResponse(
        windows=len(pick), contact_n=contact_n, scales=tuple(scales), steps=tuple(steps),
        along_mm=along.mean(axis=2), p10_mm=np.percentile(along, 10, axis=2),
        p90_mm=np.percentile(along, 90, axis=2))
