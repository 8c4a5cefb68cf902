"""Layers seen by a rectified pair: exact inverse-mapping rendering, z-buffer and occlusion.

A layer's disparity in left-image coordinates is ``d = a·x + b·y + c + p·x² + e·y²``. A right-view
pixel ``(x_r, y)`` sees the surface point solving ``x_r = x − d(x, y)``: for fixed ``y`` that is
linear in ``x`` when ``p = 0`` and quadratic otherwise, solved exactly on the branch where
``∂x_r/∂x = 1 − ∂d/∂x > 0`` (which the layouts keep true over a layer's bounding box). Both views
therefore sample the very same surface function, so the right image sampled at ``x − d`` reproduces
the left image wherever the point is visible. The nearest layer (largest disparity) wins; a left
pixel is occluded when ``x − d`` leaves the right frame or another layer is in front there.

A layer may be translucent where it has an ``opacity`` below 1 (a vehicle's windows): its colour
there is blended over the colour of the nearest surface behind it along the same ray of that view,
which is at another disparity, so the two views disagree there. The ground truth stays the
translucent surface, as KITTI's does on the glass of its cars. A layer may also mirror its
surroundings (a :class:`Reflection`: a car's glass and paint): an image of a virtual surface at a
smaller disparity than the layer's is mixed into its colour, the same surface in both views, so the
views agree on the mirror image's disparity, not the layer's; the ground truth stays the layer's.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from .shapes import Box, Shape
from .texture import Texture

VIEWS = ("left", "right")


def _range_of_quadratic(linear: float, square: float, low: float, high: float) -> tuple[float, float]:
    """Min and max of ``linear·t + square·t²`` over ``t ∈ [low, high]``."""
    values = [linear * t + square * t * t for t in (low, high)]
    if square and low < -linear / (2 * square) < high:
        values.append(-linear * linear / (4 * square))
    return min(values), max(values)


@dataclass(frozen=True)
class Reflection:
    """A mirror image on a layer: ``image``, an RGB texture of a fronto-parallel virtual surface at
    ``disparity`` (in its own left-frame coordinates), mixed into the layer's colour by ``strength``,
    a one-channel texture in [0, 1] over the layer's surface points."""

    image: Texture
    strength: Texture
    disparity: float


@dataclass(frozen=True)
class Layer:
    """A surface: its outline (left frame), disparity plane ``(a, b, c)``, optional curvature
    ``(p, e)`` (the ``x²`` and ``y²`` coefficients), texture, optional opacity (a one-channel
    texture in [0, 1]; None: opaque everywhere) and optional :class:`Reflection`."""

    shape: Shape
    plane: tuple[float, float, float]
    texture: Texture
    curvature: tuple[float, float] = (0.0, 0.0)
    opacity: Texture | None = None
    reflection: Reflection | None = None

    def disparity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``a·x + b·y + c (+ p·x² + e·y²)`` at left-frame points."""
        a, b, c = self.plane
        disparity = a * x + b * y + c
        p, e = self.curvature
        if p:
            disparity = disparity + p * x * x
        if e:
            disparity = disparity + e * y * y
        return disparity

    def surface_x(self, view: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Left-frame x of the surface point this layer shows at ``(x, y)`` of ``view`` (NaN where
        no point of the surface's increasing branch maps there)."""
        if view == "left":
            return x
        a, b, c = self.plane
        p, e = self.curvature
        offset = x + b * y + c
        if e:
            offset = offset + e * y * y
        if not p:
            return offset / (1 - a)
        slope = 1 - a
        with np.errstate(invalid="ignore"):
            root = np.sqrt(slope * slope - 4 * p * offset)
        # The root of p·x² − slope·x + offset = 0 with slope − 2p·x = root ≥ 0, in the form that
        # stays accurate as p → 0.
        return 2 * offset / (slope + root)

    def disparity_range(self, box: Box) -> tuple[float, float]:
        """Exact min and max of the disparity over ``box`` (the surface is separable in x and y)."""
        x0, y0, x1, y1 = box
        a, b, c = self.plane
        p, e = self.curvature
        x_low, x_high = _range_of_quadratic(a, p, x0, x1)
        y_low, y_high = _range_of_quadratic(b, e, y0, y1)
        return x_low + y_low + c, x_high + y_high + c

    def view_bbox(self, view: str) -> Box | None:
        """Bounds of the layer in ``view`` (None: unbounded); the right view shifts by ``−d``."""
        box = self.shape.bbox()
        if box is None or view == "left":
            return box
        low, high = self.disparity_range(box)
        return box[0] - high, box[1], box[2] - low, box[3]

    def candidates(self, view: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Indices of the points that may fall on the layer in ``view`` (bounding-box test)."""
        box = self.view_bbox(view)
        if box is None:
            return np.arange(x.size)
        x0, y0, x1, y1 = box
        return np.flatnonzero((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1))


Front = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class StereoScene:
    """Layers seen by a rectified pair of ``height``×``width`` views; the first layer is the
    background and covers the whole plane (so every point sees some surface)."""

    layers: tuple[Layer, ...]
    height: int
    width: int

    def __post_init__(self) -> None:
        if not self.layers or self.layers[0].shape.bbox() is not None:
            raise ValueError("a scene's first layer must be a background covering everything (Everywhere)")
        if self.layers[0].curvature[0]:
            raise ValueError("the background may curve along y only (its x² coefficient must be 0)")

    @cached_property
    def _depth_order(self) -> tuple[int, ...]:
        """Object layers, nearest reach first: later, farther layers then skip covered points."""
        reach = [layer.disparity_range(layer.shape.bbox())[1] for layer in self.layers[1:]]
        return tuple(1 + int(i) for i in np.argsort(reach, kind="stable")[::-1])

    def visible_surface(self, view: str, x: np.ndarray, y: np.ndarray) -> Front:
        """What ``view`` sees at points ``(x, y)`` (any real coordinates, flattened): disparity,
        layer index and left-frame x of the surface point, each ``[N]`` (z-buffer by disparity, ties
        to the lower layer index)."""
        x, y = np.ravel(np.asarray(x, np.float64)), np.ravel(np.asarray(y, np.float64))
        return self._surface_at(view, x, y, self._depth_order)

    def _surface_at(self, view: str, x: np.ndarray, y: np.ndarray, layers: tuple[int, ...]) -> Front:
        """:meth:`visible_surface` of flat points, seeing only the background and ``layers``."""
        # Sorted by y, the points form rows (of one point each) that a layer's bounding box cuts to a band.
        order = None if np.all(y[1:] >= y[:-1]) else np.argsort(y, kind="stable")
        if order is None:
            return tuple(values.ravel() for values in self._resolve(view, x[:, None], y, None, layers))
        unsorted = tuple(np.empty_like(x, dtype=dtype) for dtype in (np.float64, np.int64, np.float64))
        for target, values in zip(unsorted, self._resolve(view, x[order, None], y[order], None, layers)):
            target[order] = values.ravel()
        return unsorted

    def _resolve(self, view: str, x: np.ndarray, row_y: np.ndarray, offsets: tuple[float, float] | None,
                 layers: tuple[int, ...] | None = None) -> Front:
        """The z-buffer of ``view`` at points ``x`` ``[R, C]`` in rows of sorted ``row_y`` ``[R]``
        over the background and ``layers`` (None: every layer); ``offsets``: see :meth:`_zbuffer`."""
        if view not in VIEWS:
            raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
        background, y = self.layers[0], row_y[:, None]
        # Writable copies: _zbuffer updates them in place.
        surface_x = np.array(np.broadcast_to(background.surface_x(view, x, y), x.shape), np.float64, order="C")
        front = (np.ascontiguousarray(background.disparity(surface_x, y)), np.zeros(x.shape, np.int64), surface_x)
        self._zbuffer(view, x, row_y, offsets, front, self._depth_order if layers is None else layers)
        return front

    def _zbuffer(self, view: str, x: np.ndarray, row_y: np.ndarray, offsets: tuple[float, float] | None,
                 front: Front, layers: tuple[int, ...]) -> None:
        """Let ``layers`` (indices) update ``front`` (disparity, layer index and surface x, each
        ``[R, C]`` like ``x``) in place wherever they are nearer, or as near with a lower index.

        Row ``r`` of ``x`` lies at ``y = row_y[r]`` (sorted). ``offsets = (low, high)`` promises
        ``x[r, c] = c − o`` with ``low <= o <= high`` (pixel grids), which lets each layer visit only
        the columns its bounding box can reach; None: any x.
        """
        on_grid = offsets == (0.0, 0.0)
        for index in layers:
            layer = self.layers[index]
            box = layer.view_bbox(view)
            reach = np.inf if box is None else layer.disparity_range(layer.shape.bbox())[1]
            rows, cols = _band(row_y, box), _columns(box, offsets, reach, x.shape[1])
            best, best_layer, surface_x = (values[rows, cols] for values in front)
            xs = np.arange(cols.start, cols.stop, dtype=np.float64) if on_grid else x[rows, cols]
            ys = row_y[rows, None]
            # Points already showing something nearer than this layer can get stay as they are.
            todo = best <= reach
            if box is not None and not on_grid:
                todo &= (xs >= box[0]) & (xs <= box[2])
            xs = np.broadcast_to(layer.surface_x(view, xs, ys), todo.shape)
            disparity = np.broadcast_to(layer.disparity(xs, ys), todo.shape)
            won = disparity > best
            tied = disparity == best
            if tied.any():
                won |= tied & (index < best_layer)
            won &= todo
            won[won] = layer.shape.contains(xs[won], np.broadcast_to(ys, todo.shape)[won])
            for target, value in zip((best, best_layer, surface_x), (disparity, index, xs)):
                np.copyto(target, value, where=won)

    def _colors(self, layer_index: np.ndarray, surface_x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Texture colours ``[N, 3]`` of the surface points ``(surface_x, y)`` on their layers."""
        # A stable sort of 16-bit keys is a radix sort: the points of each layer, in order.
        order = np.argsort(layer_index.astype(np.uint16), kind="stable")
        counts = np.bincount(layer_index, minlength=len(self.layers))
        stops = np.cumsum(counts)
        xs, ys = surface_x[order], y[order]
        planes = np.empty((3, y.size), np.float32)
        for layer, start, stop in zip(self.layers, stops - counts, stops):
            if stop > start:
                planes[:, start:stop] = layer.texture.sample_planes(xs[start:stop], ys[start:stop])
        color = np.empty((y.size, 3), np.float32)
        # A channel at a time: numpy scatters single values three times faster than transposed rows.
        for channel, plane in zip(color.T, planes):
            channel[order] = plane
        return color

    def _shade(self, view: str, x: np.ndarray, y: np.ndarray, layer_index: np.ndarray,
               surface_x: np.ndarray) -> np.ndarray:
        """Colours ``[N, 3]`` that ``view`` sees at flat points ``(x, y)`` whose nearest surfaces are
        ``layer_index`` at ``surface_x``: their texture, blended over the surface behind where a
        translucent layer is in front, then mixed with the mirror images of reflective layers."""
        color = self._colors(layer_index, surface_x, y)
        for index in self._translucent:
            self._see_through(view, x, y, layer_index, surface_x, index, color)
        for index in self._reflective:
            self._mirror(view, x, y, layer_index, surface_x, index, color)
        return color

    def _see_through(self, view: str, x: np.ndarray, y: np.ndarray, layer_index: np.ndarray,
                     surface_x: np.ndarray, index: int, color: np.ndarray) -> None:
        """Blend, in place, translucent layer ``index`` over what ``view`` sees behind it."""
        points = np.flatnonzero(layer_index == index)
        opacity = self.layers[index].opacity.sample_planes(surface_x[points], y[points])[0]
        seen_through = opacity < 1
        points, opacity = points[seen_through], opacity[seen_through, None]
        if not points.size:
            return
        others = tuple(i for i in self._depth_order if i != index)
        _, behind, behind_x = self._surface_at(view, x[points], y[points], others)
        color[points] = opacity * color[points] + (1 - opacity) * self._colors(behind, behind_x, y[points])

    def _mirror(self, view: str, x: np.ndarray, y: np.ndarray, layer_index: np.ndarray,
                surface_x: np.ndarray, index: int, color: np.ndarray) -> None:
        """Mix, in place, the mirror image of reflective layer ``index`` into its colour."""
        reflection = self.layers[index].reflection
        points = np.flatnonzero(layer_index == index)
        strength = reflection.strength.sample_planes(surface_x[points], y[points])[0]
        shown = strength > 0
        points, strength = points[shown], strength[shown, None]
        # The virtual point a right-view pixel sees lies its disparity further right in the left frame.
        virtual_x = x[points] + reflection.disparity if view == "right" else x[points]
        mirrored = reflection.image.sample_planes(virtual_x, y[points]).T
        color[points] = (1 - strength) * color[points] + strength * mirrored

    @cached_property
    def _translucent(self) -> tuple[int, ...]:
        return tuple(i for i, layer in enumerate(self.layers) if layer.opacity is not None)

    @cached_property
    def _reflective(self) -> tuple[int, ...]:
        return tuple(i for i, layer in enumerate(self.layers) if layer.reflection is not None)

    def sample(self, view: str, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Colour ``[N, 3]``, disparity ``[N]`` and layer index ``[N]`` of ``view`` at any real
        coordinates: the continuous image, which :meth:`render` samples at pixel centres."""
        x, y = np.ravel(np.asarray(x, np.float64)), np.ravel(np.asarray(y, np.float64))
        disparity, layer_index, surface_x = self.visible_surface(view, x, y)
        return self._shade(view, x, y, layer_index, surface_x), disparity, layer_index

    def pixel_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """x and y of every pixel centre, each ``[H, W]`` float64 (read-only views)."""
        return _pixel_grid(self.height, self.width)

    def render(self, view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Image ``[H, W, 3]`` float32, disparity ``[H, W]`` and layer index ``[H, W]`` of ``view``."""
        xs, ys = self.pixel_grid()
        disparity, layer, surface_x = self._resolve(view, xs, ys[:, 0], (0.0, 0.0))
        color = self._shade(view, xs.ravel(), ys.ravel(), layer.ravel(), surface_x.ravel())
        return color.reshape(self.height, self.width, 3), disparity, layer

    def occlusion(self, disparity: np.ndarray, layer: np.ndarray) -> np.ndarray:
        """Left pixels not visible in the right view, from the left render's disparity and layers.

        Occluded: ``x − d`` falls left of the right frame's first pixel centre, or the right view
        shows another layer there (a nearer one; the same surface always maps to the same point).
        """
        xs, ys = self.pixel_grid()
        x_right = xs - disparity
        out_of_frame = x_right < 0
        # Seeded with the left surface itself, only layers in front of it (or tied with a lower
        # index) can take a point over, so nothing behind it needs testing; points out of the right
        # frame are seeded infinitely near, which no bounded layer even tests.
        front = tuple(np.array(values, dtype, order="C") for values, dtype in
                      ((np.where(out_of_frame, np.inf, disparity), np.float64), (layer, np.int64), (xs, np.float64)))
        offsets = (float(disparity.min()), float(disparity.max()))
        self._zbuffer("right", x_right, ys[:, 0], offsets, front, (0, *self._depth_order))
        return out_of_frame | (front[1] != layer)


def _band(row_y: np.ndarray, box: Box | None) -> slice:
    """The rows of sorted ``row_y`` within ``box`` (all of them for None)."""
    if box is None:
        return slice(0, row_y.size)
    return slice(int(np.searchsorted(row_y, box[1], side="left")), int(np.searchsorted(row_y, box[3], side="right")))


def _columns(box: Box | None, offsets: tuple[float, float] | None, reach: float, width: int) -> slice:
    """The columns whose points ``x = c − o`` (``o`` within ``offsets``, and at most ``reach``: farther
    points are never taken over) can fall within ``box``'s x range, exactly those for ``o = 0``;
    all for None."""
    if box is None or offsets is None:
        return slice(0, width)
    if offsets == (0.0, 0.0):
        return slice(int(np.clip(np.ceil(box[0]), 0, width)), int(np.clip(np.floor(box[2]) + 1, 0, width)))
    low, high = offsets[0], min(offsets[1], reach)
    return slice(max(0, int(np.floor(box[0] + low)) - 1), max(0, min(width, int(np.floor(box[2] + high)) + 2)))


@lru_cache(maxsize=8)
def _pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    xs = np.broadcast_to(np.arange(width, dtype=np.float64), (height, width))
    ys = np.broadcast_to(np.arange(height, dtype=np.float64)[:, None], (height, width))
    return xs, ys
