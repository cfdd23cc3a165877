"""The live pipeline thread over real sources: files, folders, a camera that goes away."""

import time

import cv2
import numpy as np
import pytest

from tactar.camera import CameraSource, Frame, FrameSource, ImageFolderSource, VideoFileSource
from tactar.errors import InputError, SourceDisconnected
from tactar.tactile import TactilePipeline, load_profile
from tactar.tactile.synth import synthetic_sequence


@pytest.fixture(scope="module")
def gelsight():
    return load_profile("gelsight-mini")


@pytest.fixture(scope="module")
def shear(gelsight):
    return synthetic_sequence(gelsight, "shear", n_frames=20, seed=7)


def write_folder(path, images):
    path.mkdir(parents=True, exist_ok=True)
    for i, image in enumerate(images):
        cv2.imwrite(str(path / f"frame_{i:04d}.png"), image)
    return path


def test_pipeline_tracks_a_folder_in_its_thread(tmp_path, gelsight, shear):
    folder = write_folder(tmp_path / "frames", shear.images)
    seen = []
    with TactilePipeline(gelsight, ImageFolderSource(folder), name="g", on_frame=seen.append) as p:
        assert p.wait_for_frames(20)
        deadline = time.monotonic() + 5
        while p.status != "ended" and time.monotonic() < deadline:
            time.sleep(0.01)
    assert p.status == "closed" and len(seen) == 20
    truth = shear.positions[-1] - shear.reference
    assert np.sqrt(np.mean((seen[-1].flow_px - truth) ** 2)) < 0.1
    assert p.latest() is seen[-1]
    assert p.latest_image().shape == (240, 320, 3)


class FlakySource(FrameSource):
    """A camera stand-in that unplugs after a few frames and comes back (test double)."""

    def __init__(self, images, drop_after, down_reads):
        self.images, self.drop_after, self.down_reads = images, drop_after, down_reads
        self.index = 0
        self.failures = 0

    def open(self):
        pass

    def read(self):
        if self.index == self.drop_after and self.failures < self.down_reads:
            self.failures += 1
            raise SourceDisconnected("camera unplugged")
        if self.index >= len(self.images):
            return None
        image = self.images[self.index]
        if self.index == 5:
            image = image[:100]  # a corrupt, wrong-sized frame
        self.index += 1
        return Frame(image=image, time_ns=self.index, index=self.index - 1)

    def close(self):
        pass


def test_pipeline_survives_disconnects_and_bad_frames(gelsight, shear):
    source = FlakySource(list(shear.images), drop_after=8, down_reads=2)
    pipeline = TactilePipeline(gelsight, source, name="flaky").start()
    try:
        deadline = time.monotonic() + 10
        while pipeline.status != "ended" and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        pipeline.close()
    assert pipeline.stats.disconnects == 2
    assert pipeline.stats.bad_images == 1
    assert pipeline.stats.frames == 19
    truth = shear.positions[-1] - shear.reference
    assert np.sqrt(np.mean((pipeline.latest().flow_px - truth) ** 2)) < 0.1


def test_reference_retried_until_the_grid_shows(gelsight, shear):
    blank = np.full_like(shear.images[0], 200)
    source = FlakySource([blank, blank, *shear.images], drop_after=-1, down_reads=0)
    source.images[5 + 2] = source.images[5 + 2]  # keep the wrong-size frame at index 5
    pipeline = TactilePipeline(gelsight, source, name="late")
    for _ in range(len(source.images)):
        frame = source.read()
        if frame is None:
            break
        pipeline.process(frame)
    assert pipeline.tracker.has_reference
    assert pipeline.latest().marker_count == 63


def test_missing_camera_reports_and_the_process_keeps_going(gelsight):
    camera = CameraSource("/dev/video-does-not-exist", retry_s=0.05)
    with pytest.raises(SourceDisconnected, match="cannot be opened"):
        camera.open()
    pipeline = TactilePipeline(gelsight, camera, name="cam").start()
    time.sleep(0.3)
    assert pipeline.status == "disconnected"
    assert pipeline.stats.disconnects >= 1
    assert "cannot be opened" in pipeline.stats.last_error
    pipeline.close()


def test_corrupt_and_missing_files_give_clear_errors(tmp_path):
    corrupt = tmp_path / "broken.avi"
    corrupt.write_bytes(b"RIFF" + bytes(range(256)) * 8)
    with pytest.raises(InputError, match=r"broken\.avi"), VideoFileSource(corrupt) as src:
        src.read()
    with pytest.raises(InputError, match="does not exist"):
        VideoFileSource(tmp_path / "nope.mp4").open()
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="holds no images"):
        ImageFolderSource(tmp_path / "empty").open()
