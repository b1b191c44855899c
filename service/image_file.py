"""Image files for the command-line tools (grasp-plan, grasp-calibrate): read as uint8 grey or
BGR, with one-line errors that say why a file could not be used."""

from __future__ import annotations

from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from service.errors import GraspServiceError


class ImageFileError(GraspServiceError):
    """An image file cannot be read or decoded (the message says which, and why)."""


def read_image(path: Path) -> NDArray[np.uint8]:
    """An image file as uint8 grey or BGR (alpha dropped, 16-bit scaled).

    16-bit images keep their levels (the top 8 bits, as a camera's 8-bit output would, and as
    the service reads a 16-bit PNG): a min-max stretch would turn noise 2 levels deep into full
    contrast, and min_contrast with it. Images of any other depth (float, 32-bit: no fixed
    range) are stretched from their minimum to their maximum.

    Parameters
    ----------
    path : Path
        The file.

    Returns
    -------
    numpy.ndarray
        HxW or HxWx3 uint8.

    Raises
    ------
    ImageFileError
        The file cannot be read (missing, a directory, no permission: the OS's reason), or it
        is no image OpenCV can decode (empty, another format, corrupt).
    """
    # The bytes first, then decode: a missing file is then an OSError that says so, and
    # OpenCV does not print its own warning about it.
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageFileError(f"cannot read {path}: {exc.strerror or exc}") from exc
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if image is None:
        raise ImageFileError(
            f"cannot read an image from {path}: not an image file OpenCV can decode"
        )
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.dtype == np.uint16:
        image = np.right_shift(image, 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        if image.dtype.kind == "f" and not np.isfinite(image).all():
            # Min-max stretching over inf made every pixel 0 (planned as "no part", exit 0).
            raise ImageFileError(
                f"cannot plan on {path}: its floating-point pixels include inf or NaN"
            )
        image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return cast(NDArray[np.uint8], image)
