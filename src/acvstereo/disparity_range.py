"""The network's disparity range, ``max_disp`` px of the matched image, and how to stay within it: the
warning for a result that crowds its top, and the scale ``scale="auto"`` matches a pair at."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

if TYPE_CHECKING:
    from .predict import Prediction

# The range warning: more than TOP_SHARE of the valid pixels within TOP_BAND_PX of max_disp. The band
# is wider than the last levels because out-of-range parts rarely come out at the limit itself: the
# bundled weights match a 176 px shift exactly but put one of 184 px or more at 90 to 110 px, so the
# sign left in the result is a crowd of pixels just under the limit, where the scene crosses it.
TOP_BAND_PX = 16
TOP_SHARE = 0.01
# scale="auto": the scale that brings the expected largest disparity to AUTO_MARGIN of max_disp (below
# the top band); without a calibration, that disparity is the AUTO_PERCENTILE-th percentile of a pass at
# AUTO_PROBE_SCALE (1/16 of the pixels, disparities up to 4 max_disp), or larger to keep
# AUTO_PROBE_MIN_SIDE px a side on small images.
AUTO_MARGIN = 0.9
AUTO_PERCENTILE = 99.5
AUTO_PROBE_SCALE = 0.25
AUTO_PROBE_MIN_SIDE = 64


class DisparityRangeWarning(UserWarning):
    """A result crowds the top of the disparity range: nearer parts of the scene are probably beyond it."""


def _matched_disparities(prediction: Prediction) -> np.ndarray:
    """The valid (positive) disparities of ``prediction`` in the pixels the network matched."""
    width = prediction.disparity.shape[1]
    valid = prediction.disparity[prediction.disparity > 0]
    return valid * (round(width * prediction.scale) / width)


def range_warning(prediction: Prediction, max_disp: int = 192) -> str | None:
    """Why ``prediction`` is probably out of range, or None: the rule is more than ``TOP_SHARE`` (1 %)
    of its valid pixels within ``TOP_BAND_PX`` (16 px) of ``max_disp``, in the pixels matched."""
    matched = _matched_disparities(prediction)
    share = float(np.mean(matched >= max_disp - TOP_BAND_PX)) if matched.size else 0.0
    if share <= TOP_SHARE:
        return None
    return (f"{share:.1%} of the valid pixels are within {TOP_BAND_PX} px of the {max_disp} px disparity limit "
            f"(the warning's rule: more than {TOP_SHARE:.0%}), at scale {prediction.scale:g}: nearer parts of the "
            f"scene are probably beyond the limit and come out wrong; match at a smaller scale (--scale 0.5 / "
            f"scale=0.5), or let --scale auto / scale='auto' choose it")


def expected_disparity(calib: Mapping[str, Any], width: int) -> float | None:
    """The largest disparity a Middlebury calibration expects in an image ``width`` px wide: its
    ``vmax`` (a tight bound), else its ``ndisp`` (a conservative one), rescaled from the calibration's
    own ``width`` where it gives one; None for a calibration with neither (KITTI's)."""
    bound = calib.get("vmax") or calib.get("ndisp")
    if not bound:
        return None
    return float(bound) * width / calib["width"] if calib.get("width") else float(bound)


def fitting_scale(disparity: float, max_disp: int = 192, max_scale: float = 1.0) -> float:
    """The largest scale ≤ ``max_scale``, in hundredths, that brings a ``disparity`` (input px) to at
    most ``AUTO_MARGIN`` × ``max_disp`` matched px."""
    if disparity <= 0:
        return max_scale
    # The 1e-9 keeps an exact hundredth (0.72 for 240 px) from flooring to the one below.
    return min(max_scale, max(0.01, math.floor(100 * AUTO_MARGIN * max_disp / disparity + 1e-9) / 100))


def probe_scale(height: int, width: int) -> float:
    """The scale of the pass that estimates a pair's largest disparity for ``scale="auto"``."""
    return min(1.0, max(AUTO_PROBE_SCALE, AUTO_PROBE_MIN_SIDE / min(height, width)))
