"""``tactar record --sim --placement stratified``: the demonstrations' objects cover the
task's placement ranges evenly (one episode in each 1/N of every range), the recorded object
poses start where the metadata says, and a placement the command cannot honour is refused."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from tactar.record import load_episode
from tactar.sim.tasks import TASKS, make_task
from tactar.sim.tasks.peel import CUCUMBER_POS
from tests.conftest import tactar_command

ARGS = ["record", "--sim", "--task", "peel", "--seconds", "0.3", "--no-cameras",
        "--no-tactile-images"]


def test_stratified_episodes_cover_every_range_and_start_where_they_say(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    done = subprocess.run([*tactar_command(), *ARGS, "--episodes", "4", "--seed", "3",
                           "--placement", "stratified", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    episodes = [load_episode(f, images=False) for f in sorted(out.glob("*.mcap"))]
    assert [e.metadata["seed"] for e in episodes] == [3, 4, 5, 6]
    placements = np.array([e.metadata["placement"] for e in episodes])
    assert all(e.metadata["placement_from"] == "given" for e in episodes)
    low, high = np.array(TASKS["peel"].placement_ranges).T
    strata = np.floor((placements - low) / (high - low) * 4).astype(int)
    for column in strata.T:  # x, y, z offsets and yaw: one episode in each quarter
        assert sorted(column.tolist()) == [0, 1, 2, 3]
    for e, p in zip(episodes, placements, strict=True):
        track = e.objects["cucumber"]
        np.testing.assert_allclose(track.position_m[0], CUCUMBER_POS + p[:3], atol=2e-6)
        w, _, _, z = track.quat_wxyz[0]
        assert abs(2 * np.arctan2(z, w) - p[3]) < 2e-6


def test_random_placement_is_the_seeds_and_bad_placements_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    done = subprocess.run([*tactar_command(), *ARGS, "--seed", "8", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (episode,) = [load_episode(f, images=False) for f in out.glob("*.mcap")]
    assert episode.metadata["placement_from"] == "seed"
    np.testing.assert_allclose(episode.metadata["placement"],
                               make_task("peel", seed=8).placement, atol=1e-6)
    for wrong, says in ((["--placement", "grid"], "--placement must be random or stratified"),
                        (["--placement", "stratified", "--through-server"],
                         "--through-server's task places them from --seed")):
        bad = subprocess.run([*tactar_command(), *ARGS, *wrong, "--out", str(out)],
                             capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2 and says in bad.stderr, bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1
    assert len(list(out.glob("*.mcap"))) == 1  # nothing recorded
