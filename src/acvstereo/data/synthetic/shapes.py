"""Outlines of surfaces in left-frame coordinates: exact point-in-shape tests and bounding boxes.

Every shape answers ``contains(x, y)`` for arbitrary real points (so both views can test the very
surface points they see) and ``bbox()`` (``None`` for the unbounded background), used to restrict
rendering to the pixels a layer can reach.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

Box = tuple[float, float, float, float]


class Shape(Protocol):
    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray: ...

    def bbox(self) -> Box | None: ...


class Everywhere:
    """The background's shape: covers the whole plane."""

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """All true."""
        return np.ones(np.shape(x), bool)

    def bbox(self) -> None:
        """No bound."""
        return None


@dataclass(frozen=True)
class Polygon:
    """A simple polygon, vertices ``[K, 2]`` as (x, y)."""

    vertices: np.ndarray

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Even-odd rule, one edge at a time (points of any shape); where the points are sorted by
        y, as the renderer passes them, each edge visits only the run of points it straddles."""
        shape, x, y = np.shape(x), np.ravel(x), np.ravel(y)
        inside = np.zeros(x.shape, bool)
        by_row = bool(np.all(y[1:] >= y[:-1])) and not np.isnan(self.vertices).any()
        for (xi, yi), (xj, yj) in zip(self.vertices, np.roll(self.vertices, 1, axis=0)):
            if yi == yj:
                continue  # a horizontal edge straddles no row
            if by_row:  # the points with min(yi, yj) <= y < max(yi, yj)
                run, straddles = slice(*np.searchsorted(y, sorted((yi, yj)))), True
            else:
                run, straddles = slice(None), (yi > y) != (yj > y)
            # A vertical edge's crossing is xi at every row it straddles (the formula adds ±0 there).
            crossing_x = xi if xi == xj else xi + (y[run] - yi) * (xj - xi) / (yj - yi)
            inside[run] ^= straddles & (x[run] < crossing_x)
        return inside.reshape(shape)

    def bbox(self) -> Box:
        """(x0, y0, x1, y1)."""
        (x0, y0), (x1, y1) = self.vertices.min(axis=0), self.vertices.max(axis=0)
        return float(x0), float(y0), float(x1), float(y1)


@dataclass(frozen=True)
class Ellipse:
    """A rotated ellipse: centre (x, y), semi-axes (a, b), rotation in radians."""

    center: tuple[float, float]
    axes: tuple[float, float]
    angle: float

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Inside or on the boundary."""
        dx, dy = x - self.center[0], y - self.center[1]
        cos, sin = np.cos(self.angle), np.sin(self.angle)
        along, across = dx * cos + dy * sin, -dx * sin + dy * cos
        return (along / self.axes[0]) ** 2 + (across / self.axes[1]) ** 2 <= 1

    def bbox(self) -> Box:
        """Axis-aligned bounds of the rotated ellipse."""
        cos, sin = np.cos(self.angle), np.sin(self.angle)
        half_w = float(np.hypot(self.axes[0] * cos, self.axes[1] * sin))
        half_h = float(np.hypot(self.axes[0] * sin, self.axes[1] * cos))
        return self.center[0] - half_w, self.center[1] - half_h, self.center[0] + half_w, self.center[1] + half_h


@dataclass(frozen=True)
class Segment:
    """A thin structure (pole, wire): points within ``half_width`` of the segment p0–p1."""

    p0: tuple[float, float]
    p1: tuple[float, float]
    half_width: float

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance to the segment at most ``half_width``."""
        (x0, y0), (x1, y1) = self.p0, self.p1
        ex, ey = x1 - x0, y1 - y0
        t = np.clip(((x - x0) * ex + (y - y0) * ey) / (ex * ex + ey * ey), 0, 1)
        return (x - x0 - t * ex) ** 2 + (y - y0 - t * ey) ** 2 <= self.half_width**2

    def bbox(self) -> Box:
        """Bounds of the end points grown by the half width."""
        w = self.half_width
        return (min(self.p0[0], self.p1[0]) - w, min(self.p0[1], self.p1[1]) - w,
                max(self.p0[0], self.p1[0]) + w, max(self.p0[1], self.p1[1]) + w)


@dataclass(frozen=True)
class Blob:
    """A smooth star-shaped outline: radius ``r(θ) = radius · (1 + Σ_k c_k cos kθ + s_k sin kθ)``,
    harmonics ``k = 1..K`` from ``cos_terms``/``sin_terms`` (keep ``Σ|c_k| + |s_k| < 1``)."""

    center: tuple[float, float]
    radius: float
    cos_terms: tuple[float, ...]
    sin_terms: tuple[float, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "_box", self._outline_bounds())

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Inside or on the outline (the centre included)."""
        dx, dy = np.subtract(x, self.center[0]), np.subtract(y, self.center[1])
        rho = np.sqrt(dx * dx + dy * dy)
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse = 1 / rho
        cos_1, sin_1 = dx * inverse, dy * inverse
        # cos kθ, sin kθ by the angle-addition recurrence (no trigonometric calls).
        profile, cos_k, sin_k = np.ones_like(rho), cos_1, sin_1
        for order, (a_k, b_k) in enumerate(zip(self.cos_terms, self.sin_terms)):
            if order:
                cos_k, sin_k = cos_k * cos_1 - sin_k * sin_1, sin_k * cos_1 + cos_k * sin_1
            profile += a_k * cos_k
            profile += b_k * sin_k
        return (rho <= self.radius * profile) | (rho == 0)

    def _outline_bounds(self, samples: int = 128) -> Box:
        """Bounds of the outline sampled at ``samples`` angles, grown by the farthest the outline can
        travel between two samples (speed ``|dP/dθ| <= r_max + max |r'|``)."""
        theta = np.linspace(0, 2 * np.pi, samples, endpoint=False)
        orders = np.arange(1, len(self.cos_terms) + 1)
        cos_terms, sin_terms = np.asarray(self.cos_terms), np.asarray(self.sin_terms)
        harmonics = cos_terms * np.cos(np.outer(theta, orders)) + sin_terms * np.sin(np.outer(theta, orders))
        radius = self.radius * (1 + harmonics.sum(axis=1))
        xs, ys = self.center[0] + radius * np.cos(theta), self.center[1] + radius * np.sin(theta)
        speed = self.radius * (1 + (orders + 1) @ (np.abs(cos_terms) + np.abs(sin_terms)))
        margin = speed * np.pi / samples
        return float(xs.min() - margin), float(ys.min() - margin), float(xs.max() + margin), float(ys.max() + margin)

    def bbox(self) -> Box:
        """Bounds of the outline (sampled, grown by a bound on the sampling error)."""
        return self._box


@dataclass(frozen=True)
class Holed:
    """A shape with a hole cut out of it (a ring, a frame, a handle): ``outer`` minus ``hole``."""

    outer: Shape
    hole: Shape

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """In the outer shape and not in the hole (tested only inside the outer shape)."""
        x, y = np.broadcast_arrays(x, y)
        inside = self.outer.contains(x, y)
        inside[inside] = ~self.hole.contains(x[inside], y[inside])
        return inside

    def bbox(self) -> Box | None:
        """The outer shape's bounds."""
        return self.outer.bbox()


@dataclass(frozen=True)
class Bars:
    """Parallel straight bars without end (the slats of a grating or a bench back): points whose
    offset along the direction ``angle`` lies within ``half_width`` of ``phase + k · period``."""

    angle: float
    period: float
    half_width: float
    phase: float = 0.0

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Within ``half_width`` of a bar's centre line."""
        offset = np.multiply(x, np.cos(self.angle)) + np.multiply(y, np.sin(self.angle)) - self.phase
        return np.abs(offset - self.period * np.round(offset / self.period)) <= self.half_width

    def bbox(self) -> None:
        """Unbounded: bars are cut to size by the shape they sit in (:class:`Holed`)."""
        return None


@dataclass(frozen=True)
class Spokes:
    """``count`` rays from ``center``, evenly spaced from the direction ``angle`` (a wheel's spokes):
    points within ``half_width`` of the nearest ray."""

    center: tuple[float, float]
    count: int
    half_width: float
    angle: float = 0.0

    def __post_init__(self) -> None:
        if self.count < 3:
            raise ValueError(f"spokes need count >= 3 (the nearest ray then lies ahead), got {self.count}")

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance to the nearest ray at most ``half_width``."""
        dx, dy = np.subtract(x, self.center[0]), np.subtract(y, self.center[1])
        sector = 2 * np.pi / self.count
        within = np.mod(np.arctan2(dy, dx) - self.angle, sector)
        apart = np.minimum(within, sector - within)  # <= pi / count: the nearest ray is ahead of the point
        return np.hypot(dx, dy) * np.sin(apart) <= self.half_width

    def bbox(self) -> None:
        """Unbounded: spokes are cut to size by the shape they sit in (:class:`Holed`)."""
        return None
