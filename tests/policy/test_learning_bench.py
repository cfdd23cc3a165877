"""``tactar bench learning`` end to end at toy size: demonstrations, one export, a training
per variant, evaluations per variation, and the tables (markdown, JSON, plot); a second run
reuses everything it finds."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests.conftest import tactar_command

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def test_learning_benchmark_writes_the_tables_and_reuses_its_work(tmp_path: Path) -> None:
    out = tmp_path / "results"
    args = [*tactar_command(), "bench", "learning", "--tasks", "peel", "--out", str(out),
            "--demos", "2", "--seeds", "1", "--variants", "rdp,dp",
            "--variations", "none,after-contact", "--tokenizer-epochs", "1",
            "--diffusion-epochs", "1", "--unet-dims", "16,32", "--push-in-contact", "across",
            "--anchors", "peel=cucumber,wipe=vase", "--json"]
    p = subprocess.run(args, capture_output=True, text=True, timeout=500)
    assert p.returncode == 0, p.stdout + p.stderr
    result = json.loads(p.stdout.strip().splitlines()[-1])
    cells = result["tables"]["peel"]
    assert set(cells) == {"rdp", "dp"} and set(cells["rdp"]) == {"none", "after-contact"}
    assert all(0.0 <= c["mean"] <= 1.0 and len(c["scores"]) == 1
               for row in cells.values() for c in row.values())
    names = [f["name"] for f in result["figures"]]
    assert "peel: RDP - DP after contact" in names
    table = (out / "results.md").read_text()
    assert "| rdp |" in table and "| dp |" in table and "after-contact" in table
    assert "only across the tool in contact" in table
    assert "peel's relative actions anchored at the cucumber" in table and "vase" not in table
    from tactar.policy._policy import load_checkpoint

    for variant in ("rdp", "dp"):  # trained and evaluated on the cucumber's frame
        assert load_checkpoint(out / "peel" / variant / "policy.pt")[1].window.anchor == "cucumber"
    from tactar.record import load_episode

    demo = load_episode(next((out / "peel" / "demos").glob("*.mcap")), images=False)
    assert demo.metadata["push_in_contact"] == "across"
    assert (out / "results.png").read_bytes()[:4] == b"\x89PNG"
    stamp = (out / "peel" / "rdp" / "policy.pt").stat().st_mtime_ns
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    bad = subprocess.run([*args[:-2], "peel:cucumber"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode != 0 and "--anchors must look like" in bad.stderr
    assert (out / "peel" / "rdp" / "policy.pt").stat().st_mtime_ns == stamp  # reused
