"""Synthetic stereo pairs with exact disparity: textured surfaces rendered with exact occlusion.

A scene is a background surface plus foreground objects (:mod:`.shapes`), each a :class:`Layer`
with its own disparity surface in left-image coordinates and a texture on that surface
(:mod:`.texture`). Both views are rendered by inverse mapping (:mod:`.scene`): a right-view pixel
sees, on each layer, the surface point that projects there, and the nearest layer wins, so the right
image sampled at ``x − d`` reproduces the left image wherever the point is visible and the
occlusion mask is exact.

Two generators (``generator=`` of :func:`generate_pair`, :func:`random_scene`, :class:`SyntheticStereo`):

* ``"v2"`` (default): every surface textured (:mod:`.patterns`), a slanted / curved background and
  10–60 overlapping objects spreading over the whole disparity range (:mod:`.layout`), and a
  realistic shared camera with small left/right differences (:mod:`.camera`). See docs/synthetic.md.
  ``layout="driving"`` makes streets seen from a car-mounted camera instead (:mod:`.driving`).
* ``"v1"``: the original scenes, reproduced exactly (:mod:`.layout_v1`, :mod:`.patterns_v1`).
"""
from __future__ import annotations

from .dataset import SyntheticStereo
from .pairs import GENERATORS, LAYOUTS, generate_pair, make_texture, random_scene
from .patterns_v1 import COLOR_PHOTOS, GRAY_PHOTOS
from .scene import VIEWS, Layer, StereoScene
from .shapes import Bars, Blob, Ellipse, Everywhere, Holed, Polygon, Segment, Spokes
from .texture import TEXTURE_SIZE, Texture

__all__ = [
    "Texture",
    "Everywhere",
    "Polygon",
    "Ellipse",
    "Segment",
    "Blob",
    "Holed",
    "Bars",
    "Spokes",
    "Layer",
    "StereoScene",
    "GENERATORS",
    "LAYOUTS",
    "make_texture",
    "random_scene",
    "generate_pair",
    "SyntheticStereo",
]
