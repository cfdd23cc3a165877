"""``tactar bench feedback``: which way a trained fast policy answers its feedback.

Offline, on a dataset's in-contact windows (:func:`tactar.policy.feedback_response`): the
decoded targets' motion along the contact force when the feedback is moved to that of no
contact. A reactive policy presses on (< 0 mm) when the object moves away; a decoder that
learned the feedback as an effect of its actions (the copycat) retracts (> 0 mm), which turns
a lost contact into a lift-off. The target is therefore 0 mm, as a ceiling.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from tactar.bench._result import BenchResult
from tactar.bench._util import Figure, machine_reference_us

if TYPE_CHECKING:  # the policy package imports torch: only when the probe runs
    from tactar.policy import FeedbackResponse

TARGET_LOST_CONTACT_MM = 0.0
DEAD_BAND_MM = 1.0  # less than this is no answer: the pad's give is ~1 mm per 0.5 N


def run(checkpoint: Path, dataset: Path, *, contact_n: float = 3.0,
        plot: Path | None = None) -> BenchResult:
    from tactar.policy import feedback_response

    reference_us = machine_reference_us()
    r = feedback_response(checkpoint, dataset, contact_n=contact_n)
    last = r.steps[-1]
    figures = [Figure(f"target motion along the contact force at step {last} when contact is "
                      "lost (> 0: retracts)", r.lost_contact_mm, TARGET_LOST_CONTACT_MM, "mm")]
    notes = [f"{r.windows} windows in contact (> {r.contact_n:g} N at every step of the chunk); "
             "mean [p10, p90] motion along the contact force, mm, per feedback scale "
             "(0: no contact, 1: as recorded):"]
    for i, s in enumerate(r.scales):
        cells = ", ".join(f"step {k}: {r.along_mm[i, j]:+.1f} [{r.p10_mm[i, j]:+.1f}, "
                          f"{r.p90_mm[i, j]:+.1f}]" for j, k in enumerate(r.steps))
        notes.append(f"  x{s:g}: {cells}")
    notes.append(_verdict(r.lost_contact_mm))
    if plot is not None:
        notes.append(f"plot: {_plot(r, plot, Path(checkpoint).name)}")
    return BenchResult(title=f"fast policy's answer to its feedback: {checkpoint} on {dataset}",
                       figures=figures, notes=notes, data=r.to_dict(), reference_us=reference_us)


def _verdict(lost_mm: float) -> str:
    if lost_mm > DEAD_BAND_MM:
        return ("retracts when contact is lost: the decoder reads the feedback as an effect of "
                "its actions (positive feedback)")
    if lost_mm < -DEAD_BAND_MM:
        return "presses on when contact is lost: it reacts as a force controller would"
    return (f"moves less than {DEAD_BAND_MM:g} mm when contact is lost: the decoder all but "
            "ignores it (the slow policy's next plan has to find the surface)")


def _plot(r: FeedbackResponse, path: Path, name: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4))
    for i, s in enumerate(r.scales):
        ax.plot(r.steps, r.along_mm[i], marker="o", label=f"feedback x{s:g}")
        ax.fill_between(r.steps, r.p10_mm[i], r.p90_mm[i], alpha=0.15)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("action step of the chunk")
    ax.set_ylabel("target motion along the contact force (mm)\n> 0: off the surface")
    ax.set_title(f"{name}: {r.windows} in-contact windows", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
