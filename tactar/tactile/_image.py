"""Bring camera images to a profile's working image, and refuse what cannot be one."""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from tactar.errors import InputError
from tactar.tactile._profile import SensorProfile


def to_grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(H, W) uint8 from grey, BGR or BGRA uint8 images; InputError for anything else."""
    if not isinstance(image, np.ndarray):
        raise InputError(f"expected an image array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InputError(f"expected a uint8 image, got dtype {image.dtype}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cast("NDArray[np.uint8]", cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    if image.ndim == 3 and image.shape[2] == 4:
        return cast("NDArray[np.uint8]", cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY))
    if image.ndim == 3 and image.shape[2] == 1:
        return image[:, :, 0]
    raise InputError(f"expected a grey, BGR or BGRA image, got an array of shape {image.shape}")


def check_working_size(image: NDArray[np.uint8], profile: SensorProfile) -> None:
    height, width = profile.image_shape
    if image.shape[:2] != (height, width):
        raise InputError(
            f"image is {image.shape[1]}x{image.shape[0]} but the {profile.name} working image is "
            f"{width}x{height}; convert camera images with to_working_image()"
        )


def to_working_image(image: NDArray[np.uint8], profile: SensorProfile) -> NDArray[np.uint8]:
    """Crop (profile fractions) and resize a camera image to the profile's working size.

    Raises InputError when the channels are wrong or the cropped aspect ratio is more than
    15% off the working image's (a frame from some other camera).
    """
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
        shape = getattr(image, "shape", None)
        raise InputError(f"expected a uint8 grey or BGR image, got {type(image).__name__} {shape}")
    if image.ndim == 3 and image.shape[2] not in (1, 3, 4):
        raise InputError(f"expected 1, 3 or 4 channels, got {image.shape[2]}")
    assert profile.image is not None
    height, width = profile.image_shape
    if image.shape[:2] == (height, width) and profile.image.crop == (0.0, 0.0, 1.0, 1.0):
        return image
    h, w = image.shape[:2]
    left, top, right, bottom = profile.image.crop
    x0, x1 = round(left * w), round(right * w)
    y0, y1 = round(top * h), round(bottom * h)
    cropped = image[y0:y1, x0:x1]
    ch, cw = cropped.shape[:2]
    if ch == 0 or cw == 0:
        raise InputError(f"image of {w}x{h} is too small for the {profile.name} crop")
    aspect_ratio = (cw / ch) / (width / height)
    if not 0.85 <= aspect_ratio <= 1.0 / 0.85:
        raise InputError(
            f"image is {w}x{h} (cropped {cw}x{ch}); its aspect ratio does not fit the "
            f"{profile.name} working image {width}x{height}"
        )
    if (ch, cw) == (height, width):
        return np.ascontiguousarray(cropped)
    interpolation = cv2.INTER_AREA if cw > width else cv2.INTER_LINEAR
    resized = cv2.resize(cropped, (width, height), interpolation=interpolation)
    return cast("NDArray[np.uint8]", resized)
