"""RGB arithmetic one colour plane at a time.

Images are ``[..., 3]`` with the channel axis last; an op that broadcasts a ``[...]`` array (a
shade, a coverage) or an RGB colour over that axis makes numpy's inner loops run over 3 values
each, several times slower than the same op on each colour plane. Images made here are stored as
contiguous planes (:func:`planar`), so those planes are fast to work on and to hand to torch.
"""
from __future__ import annotations

import numpy as np


def channels(image: np.ndarray, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """The colour planes of ``image`` ``[..., 3]`` (broadcast to ``shape``) as strided views: numpy
    runs ops on them far faster than on the channel axis, where its inner loops cover 3 values."""
    return np.moveaxis(image if shape is None else np.broadcast_to(image, shape), -1, 0)


def planar(shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """An uninitialised ``[..., 3]`` image of ``shape`` stored as three contiguous colour planes."""
    return np.moveaxis(np.empty((3, *shape[:-1]), dtype), 0, -1)


def scaled(image: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """``image`` ``[..., 3]`` (an RGB colour or an image) times ``factor`` ``[...]`` in every channel."""
    shape = np.broadcast_shapes(np.shape(image), (*np.shape(factor), 3))
    out = planar(shape, np.result_type(image, factor))
    for target, source in zip(channels(out), channels(image, shape)):
        np.multiply(source, factor, out=target)
    return out
