"""Input checking: what the planner accepts as an image, and its conversion to grey."""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from planner_core.errors import InvalidImageError

MIN_SIDE_PX = 8
MAX_SIDE_PX = 32768


def as_grey(image: object) -> NDArray[np.uint8]:
    """Check ``image`` and return it as a C-contiguous HxW uint8 grey image.

    Parameters
    ----------
    image : numpy.ndarray
        HxW uint8 grey, or HxWx3 uint8 BGR (HxWx1 is taken as grey).

    Returns
    -------
    numpy.ndarray
        HxW uint8.

    Raises
    ------
    InvalidImageError
        Not an ndarray, wrong dtype, wrong number of dimensions or channels, or a side outside
        [8, 32768] px.
    """
    if not isinstance(image, np.ndarray):
        raise InvalidImageError(f"expected a numpy.ndarray, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InvalidImageError(f"dtype must be uint8, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] != 3:
        raise InvalidImageError(
            f"a colour image must be HxWx3 BGR, got {image.shape[2]} channels (shape {image.shape})"
        )
    if image.ndim not in (2, 3):
        raise InvalidImageError(f"expected HxW or HxWx3, got shape {image.shape}")
    h, w = image.shape[:2]
    if h == 0 or w == 0:
        raise InvalidImageError(f"image is empty (shape {image.shape})")
    if min(h, w) < MIN_SIDE_PX or max(h, w) > MAX_SIDE_PX:
        raise InvalidImageError(
            f"sides must be in [{MIN_SIDE_PX}, {MAX_SIDE_PX}] px, got {w}x{h} (WxH)"
        )
    if image.ndim == 3:
        return cast(
            NDArray[np.uint8], cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
        )
    return cast("NDArray[np.uint8]", np.ascontiguousarray(image))
