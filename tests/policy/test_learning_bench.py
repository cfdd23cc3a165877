"""``tactar bench learning`` end to end at toy size: demonstrations, one export, a training
per variant, evaluations per variation, and the tables (markdown, JSON, plot); a second run
reuses everything it finds, and a run with another load refuses the folder."""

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
            "--demo-variations", "none,after-contact", "--placement", "stratified",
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

    demos = [load_episode(f, images=False).metadata
             for f in sorted((out / "peel" / "demos").glob("*.mcap"))]
    assert all(m["push_in_contact"] == "across" for m in demos)
    # stratified: the two cucumbers in opposite halves of every placement range
    assert all(m["placement_from"] == "given" for m in demos)
    yaws = sorted(m["placement"][3] for m in demos)
    assert yaws[0] < 0 < yaws[1]
    assert "their objects placed to cover the placement ranges evenly" in table
    assert {m["seed"]: m["variation"] for m in demos} == {0: "none", 1: "after-contact"}
    assert "recorded in turn under none, after-contact" in table
    assert (out / "results.png").read_bytes()[:4] == b"\x89PNG"
    stamp = (out / "peel" / "rdp" / "policy.pt").stat().st_mtime_ns
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    bad = subprocess.run([*args[:-2], "peel:cucumber"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode != 0 and "--anchors must look like" in bad.stderr
    assert (out / "peel" / "rdp" / "policy.pt").stat().st_mtime_ns == stamp  # reused

    def with_option(name: str, value: str) -> list[str]:
        i = args.index(name)
        return [*args[:i + 1], value, *args[i + 2:]]

    # another load: the folder's demonstrations or trainings do not answer it
    more = subprocess.run(with_option("--demos", "3"), capture_output=True, text=True,
                          timeout=60)
    assert more.returncode != 0 and "demos 2 -> 3" in more.stderr, more.stderr
    assert "holds the work of another load" in more.stderr
    assert len(demos) == len(list((out / "peel" / "demos").glob("*.mcap")))  # nothing recorded
    longer = subprocess.run(with_option("--diffusion-epochs", "2"), capture_output=True,
                            text=True, timeout=60)
    assert longer.returncode != 0 and "diffusion_epochs 1 -> 2" in longer.stderr, longer.stderr
    unstratified = subprocess.run(with_option("--placement", "random"), capture_output=True,
                                  text=True, timeout=60)
    assert unstratified.returncode != 0, unstratified.stderr
    assert "placement 'stratified' -> (default)" in unstratified.stderr
    reseeded = subprocess.run([*args, "--train-seed", "1"], capture_output=True, text=True,
                              timeout=60)
    assert reseeded.returncode != 0 and "train_seed 0 -> 1" in reseeded.stderr, reseeded.stderr
    # more seeds: the evaluations are redone, the trainings kept
    wider = subprocess.run(with_option("--seeds", "2"), capture_output=True, text=True,
                           timeout=300)
    assert wider.returncode == 0, wider.stderr
    cells = json.loads(wider.stdout.strip().splitlines()[-1])["tables"]["peel"]
    assert all(len(c["scores"]) == 2 for row in cells.values() for c in row.values())
    assert (out / "peel" / "rdp" / "policy.pt").stat().st_mtime_ns == stamp


def test_learning_benchmark_refuses_an_unknown_variation(tmp_path: Path) -> None:
    p = subprocess.run([*tactar_command(), "bench", "learning", "--tasks", "peel", "--out",
                        str(tmp_path / "r"), "--demo-variations", "none,sideways"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "sideways" in p.stderr, p.stderr
    assert not (tmp_path / "r").exists()  # stopped before recording anything


def test_each_variant_changes_only_its_own_setting_of_the_training(tmp_path: Path) -> None:
    """The bench's variants are the `tactar train` options they name, and nothing else."""
    from dataclasses import replace

    from tactar.bench.learning import VARIANTS, LearningLoad, train_config
    from tactar.policy import TrainConfig

    load = LearningLoad(unet_dims=(16, 32), train_seed=3)

    def cfg(variant: str) -> TrainConfig:
        return train_config("wipe", variant, tmp_path / "data.zarr", tmp_path / variant, load)

    base = cfg("rdp")
    assert base.model.down_dims == (16, 32) and base.seed == 3 and base.feedback == "auto"
    expected = {
        "rdp": base.model,
        "dp": replace(base.model, policy="dp"),
        "rdp-symmetric": replace(base.model, tokenizer="symmetric"),
        "rdp-force": base.model,
        "rdp-absolute": base.model,
        "rdp-small-latent": replace(base.model, latent_dim=2, downsample=8),
        "rdp-small-latent-symmetric": replace(base.model, latent_dim=2, downsample=8,
                                              tokenizer="symmetric"),
    }
    assert set(expected) == set(VARIANTS)
    for variant, model in expected.items():
        c = cfg(variant)
        assert c.model == model, variant
        assert c.feedback == ("force" if variant == "rdp-force" else "auto"), variant
        assert c.window.relative == (variant != "rdp-absolute"), variant
        assert c.window.relative_obs is None, variant  # as the cameras decide
        # --tcp-obs reaches every variant alike (DP sees what RDP sees), and is in its key
        relative = train_config("wipe", variant, tmp_path / "data.zarr", tmp_path / variant,
                                replace(load, tcp_obs="relative"))
        assert relative.window.relative_obs is True and relative.model == model, variant
        assert c.out_dir == tmp_path / variant
        assert c.tokenizer_candidates == 1, variant


def test_tokenizer_candidates_go_to_the_variants_the_probe_can_read(tmp_path: Path) -> None:
    """--tokenizer-candidates reaches every RDP variant whose decoder reads feedback in the
    TCP frame; DP, the symmetric and absolute ablations and an anchored task train one."""
    from tactar.bench.learning import VARIANTS, LearningLoad, _training_key, train_config

    load = LearningLoad(tokenizer_candidates=3, anchors={"peel": "cucumber"})
    got = {v: train_config("wipe", v, tmp_path / "d.zarr", tmp_path / v, load)
           .tokenizer_candidates for v in VARIANTS}
    assert got == {"rdp": 3, "dp": 1, "rdp-symmetric": 1, "rdp-force": 3, "rdp-absolute": 1,
                   "rdp-small-latent": 3, "rdp-small-latent-symmetric": 1}
    assert train_config("peel", "rdp", tmp_path / "d.zarr", tmp_path / "p", load
                        ).tokenizer_candidates == 1
    # a run folder made with other candidates is another training: its key says so
    assert _training_key("wipe", "rdp", load)["tokenizer_candidates"] == 3
    assert "tokenizer_candidates" not in _training_key("wipe", "rdp", LearningLoad())
    assert _training_key("wipe", "dp", LearningLoad(tcp_obs="world"))["tcp_obs"] == "world"
    assert "tcp_obs" not in _training_key("wipe", "dp", LearningLoad())


def test_rollout_checks_go_to_every_variant_alike(tmp_path: Path) -> None:
    """--select-rollouts reaches every variant, DP included (the baseline chosen the same
    way), on the task of its cell, and a run folder made without it is another training."""
    from tactar.bench.learning import VARIANTS, LearningLoad, _training_key, train_config

    load = LearningLoad(select_rollouts=6, select_every=40)
    for v in VARIANTS:
        sel = train_config("peel", v, tmp_path / "d.zarr", tmp_path / v, load).selection
        assert (sel.episodes, sel.every_epochs, sel.task, sel.seed) == (6, 40, "peel", 500), v
    assert not train_config("wipe", "dp", tmp_path / "d.zarr", tmp_path / "x",
                            LearningLoad()).selection.enabled
    assert _training_key("wipe", "dp", load)["select_rollouts"] == 6
    assert "select_rollouts" not in _training_key("wipe", "dp", LearningLoad())


def test_an_anchor_within_a_distance_reaches_every_relative_variant(tmp_path: Path) -> None:
    """``--anchors wipe=vase@0.18``: every variant with relative actions (DP too) is anchored
    at the vase within 0.18 m of it; the absolute ablation is not; malformed distances stop."""
    from tactar.bench.learning import LearningLoad, _training_key, parse_anchor, train_config
    from tactar.errors import ConfigError

    load = LearningLoad(anchors={"wipe": "vase@0.18"})
    for variant in ("rdp-small-latent", "dp"):
        w = train_config("wipe", variant, tmp_path / "d.zarr", tmp_path / variant, load).window
        assert (w.anchor, w.anchor_within) == ("vase", 0.18), variant
    w = train_config("wipe", "rdp-absolute", tmp_path / "d.zarr", tmp_path / "a", load).window
    assert (w.anchor, w.anchor_within) == (None, None)
    w = train_config("peel", "rdp", tmp_path / "d.zarr", tmp_path / "p", load).window
    assert w.anchor is None
    # another distance is another training
    assert _training_key("wipe", "rdp", load)["anchor"] == "vase@0.18"
    assert parse_anchor("vase") == ("vase", None)
    for bad in ("vase@", "vase@far", "vase@-0.1", "@0.2"):
        with pytest.raises(ConfigError, match="object@distance"):
            parse_anchor(bad)
    p = subprocess.run([*tactar_command(), "bench", "learning", "--out", str(tmp_path / "r"),
                        "--anchors", "wipe=vase@0"], capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "object@distance" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "r").exists()
