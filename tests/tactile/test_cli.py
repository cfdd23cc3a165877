"""``tactar track`` / ``tactar pca fit`` as a user runs them: a real process, real files."""

import subprocess

import cv2
import numpy as np
import pytest

from tactar.tactile import load_profile
from tactar.tactile.synth import TactileImageRenderer, reference_grid, synthetic_sequence
from tests.conftest import SHARED, tactar_command


def run(*args, cwd=None):
    return subprocess.run(
        [*tactar_command(), *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=120
    )


@pytest.fixture(scope="module")
def shear_folder(tmp_path_factory):
    seq = synthetic_sequence(load_profile("gelsight-mini"), "shear", n_frames=24, degraded=True)
    folder = tmp_path_factory.mktemp("shear")
    for i, image in enumerate(seq.images):
        cv2.imwrite(str(folder / f"{i:03d}.png"), image)
    return folder, seq


def test_track_writes_the_flow_contract_and_an_overlay(tmp_path, shear_folder):
    folder, seq = shear_folder
    out, video = tmp_path / "flow.npz", tmp_path / "overlay.mp4"
    result = run("track", folder, "--sensor", "gelsight-mini", "--out", out, "--video", video)
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip().splitlines()[-1]
    assert "24 frames, 63 markers" in line and "frames/s" in line
    with np.load(out) as data:
        assert data["reference"].shape == (63, 2) and data["reference"].dtype.kind == "f"
        assert data["flow"].shape == (24, 63, 2) and data["flow"].dtype.kind == "f"
        assert data["valid"].shape == (24, 63) and data["valid"].dtype == bool
        assert np.abs(data["flow"][0]).max() == 0.0
        truth = seq.positions - seq.reference
        assert np.sqrt(np.mean((data["flow"] - truth) ** 2)) < 0.25
    capture = cv2.VideoCapture(str(video))
    frames = 0
    while capture.read()[0]:
        frames += 1
    assert frames == 24


def test_track_errors_are_one_readable_line(tmp_path):
    corrupt = tmp_path / "corrupt.avi"
    corrupt.write_bytes(b"\x00garbage" * 100)
    result = run("track", corrupt, "--out", tmp_path / "f.npz")
    assert result.returncode != 0
    assert result.stderr.strip().startswith("error:") and "corrupt.avi" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "f.npz").exists()

    profile = load_profile("gelsight-mini")
    visible = np.ones(63, bool)
    visible[:9] = False  # the top row is hidden: 54 markers, not a 7x9 grid
    folder = tmp_path / "grid"
    folder.mkdir()
    cv2.imwrite(
        str(folder / "0.png"),
        TactileImageRenderer(profile).render(reference_grid(profile), visible=visible),
    )
    result = run("track", folder, "--out", tmp_path / "g.npz")
    assert result.returncode == 2 and "found 54 markers" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    result = run("track", folder, "--out", tmp_path / "g.npz", "--grid", "auto")
    assert result.returncode == 0 and "54 markers" in result.stdout

    result = run("track", folder, "--sensor", "no-such-sensor")
    assert result.returncode == 2 and "unknown sensor 'no-such-sensor'" in result.stderr


def test_user_sensor_profile_from_a_file(tmp_path, shear_folder):
    folder, _ = shear_folder
    text = load_profile("gelsight-mini").model_dump_json()
    import json
    import tomllib  # noqa: F401 - the profile loader reads TOML

    data = json.loads(text)
    data["name"] = "my-gelsight"
    lines = [f'name = "{data["name"]}"', f'kind = "{data["kind"]}"', f"fps = {data['fps']}"]
    for section in ("image", "markers", "mount", "display"):
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in data[section].items()]
    profile_file = tmp_path / "my-gelsight.toml"
    profile_file.write_text("\n".join(lines) + "\n")
    result = run("track", folder, "--sensor", profile_file, "--out", tmp_path / "f.npz")
    assert result.returncode == 0, result.stderr
    broken = tmp_path / "broken.toml"
    broken.write_text(profile_file.read_text().replace("rows = 7", "rows = -7"))
    result = run("track", folder, "--sensor", broken, "--out", tmp_path / "f.npz")
    assert result.returncode == 2 and "markers.rows" in result.stderr


def test_pca_fit_on_flow_files(tmp_path, shear_folder):
    folder, _ = shear_folder
    flow = tmp_path / "flow.npz"
    assert run("track", folder, "--out", flow).returncode == 0
    out = tmp_path / "calibration" / "pca" / "gelsight-mini.npz"
    result = run("pca", "fit", flow, "--sensor", "gelsight-mini", "-d", "5", "--out", out)
    assert result.returncode == 0, result.stderr
    assert "fitted 5 components on 24 frames x 63 markers" in result.stdout
    assert out.is_file() and out.with_suffix(".png").is_file()
    result = run("pca", "fit", flow, "--sensor", "mctac-5x5", "--out", tmp_path / "x.npz")
    assert result.returncode == 2 and "63 markers, but mctac-5x5 has 25" in result.stderr


@pytest.mark.skipif(not (SHARED / "data/real").is_dir(), reason="../shared/data/real not present")
def test_real_gelsight_recording(tmp_path):
    video = SHARED / "data/real/gelsight_mini_example.avi"
    out = tmp_path / "real.npz"
    result = run("track", video, "--grid", "auto", "--out", out)
    assert result.returncode == 0, result.stderr
    with np.load(out) as data:
        mag = np.linalg.norm(data["flow"], axis=-1)
        assert data["reference"].shape[0] >= 70  # ~10 x 8 markers visible, uncropped
        assert mag[:50].mean() < 0.3  # unloaded at the start
        assert 12 < mag.max() < 30  # the press and slide moves markers up to ~17 px
        assert mag[-3:].mean() < 1.0  # released: back near rest
        assert data["valid"].mean() > 0.9
