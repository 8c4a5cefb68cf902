"""Every metric against values computed by hand on tiny arrays."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from acvstereo import metrics
from acvstereo.metrics import ErrorTally, MetricAccumulator

# Valid (0 < gt < 192, finite): 1, 10, 100, 50, 20 with absolute errors 0.5, 4, 4, 0, 1.5.
GT = np.array([[1.0, 10.0, 100.0, 0.0], [50.0, 200.0, np.inf, 20.0]])
PRED = np.array([[1.5, 14.0, 104.0, 7.0], [50.0, 0.0, 3.0, 21.5]])
# Foreground: the 10, 100 and 20 pixels (plus invalid ones).
OBJ_MAP = np.array([[0, 1, 1, 0], [0, 0, 1, 1]])


def test_valid_mask_excludes_zero_too_large_and_inf():
    expected = np.array([[True, True, True, False], [True, False, False, True]])
    np.testing.assert_array_equal(metrics.valid_mask(GT), expected)
    region = np.ones_like(GT, dtype=bool)
    region[0, 0] = False
    np.testing.assert_array_equal(metrics.valid_mask(GT, mask=region), expected & region)
    assert metrics.valid_mask(GT, max_disp=1000).sum() == 6


def test_epe_d1_bad_x_by_hand():
    assert metrics.epe(PRED, GT) == pytest.approx(10 / 5)
    # Only the 10 px pixel is off by > 3 px and > 5 %; the 100 px one is only 4 % off.
    assert metrics.d1(PRED, GT) == pytest.approx(20.0)
    assert metrics.bad_x(PRED, GT, 1) == pytest.approx(60.0)
    assert metrics.bad_x(PRED, GT, 2) == pytest.approx(40.0)
    assert metrics.bad_x(PRED, GT, 3) == pytest.approx(40.0)
    assert metrics.bad_x(PRED, GT, 4) == pytest.approx(0.0)
    assert metrics.bad_x(PRED, GT, 0.25) == pytest.approx(80.0)


def test_metrics_accept_torch_and_a_region_mask():
    region = np.ones_like(GT, dtype=bool)
    region[0, 1] = False  # drops the 10 px pixel (error 4, the only D1 outlier)
    assert metrics.epe(torch.tensor(PRED), torch.tensor(GT), mask=torch.tensor(region)) == pytest.approx(6 / 4)
    assert metrics.d1(PRED, GT, mask=region) == 0.0
    assert metrics.bad_x(PRED, GT, 2, mask=region) == pytest.approx(25.0)


def test_no_valid_pixel_gives_nan_and_shape_mismatch_is_refused():
    assert math.isnan(metrics.epe(PRED, np.zeros_like(GT)))
    assert math.isnan(metrics.d1(PRED, np.zeros_like(GT)))
    with pytest.raises(ValueError, match="shape"):
        metrics.epe(PRED[:, :3], GT)
    with pytest.raises(ValueError, match="mask shape"):
        metrics.valid_mask(GT, mask=np.ones((2, 3), bool))


def test_score_counts_every_finite_positive_ground_truth_without_a_disparity_limit():
    truth = GT.copy()
    truth[0, 3] = np.nan  # unknown, like 0 and inf
    # Counted: 1, 10, 100, 50, 200 (beyond DEFAULT_MAX_DISP) and 20, errors 0.5, 4, 4, 0, 200, 1.5.
    result = metrics.score(PRED, truth, 1.5)
    assert result == metrics.DemoScores(epe=pytest.approx(210 / 6), bad2=pytest.approx(50.0), seconds=1.5)
    assert math.isnan(metrics.score(PRED, np.full_like(GT, np.nan), 0.0).epe)


def test_standard_tally_values():
    tally = metrics.standard_tally(PRED, GT)
    assert tally.values() == pytest.approx(
        {"epe": 2.0, "d1": 20.0, "thres1": 60.0, "thres2": 40.0, "thres3": 40.0, "thres4": 0.0, "thres5": 0.0}
    )
    assert tally.valid_fraction == pytest.approx(5 / 8)
    assert set(tally.denominators.values()) == {5}


def test_kitti2012_noc_and_all():
    gt_noc = GT.copy()
    gt_noc[0, 1] = 0  # the 10 px pixel is occluded: only in the "all" ground truth
    values = metrics.kitti2012_tally(PRED, gt_noc, GT).values()
    assert values == pytest.approx({
        "bad2_all": 40.0, "bad3_all": 40.0, "bad4_all": 0.0, "bad5_all": 0.0, "epe_all": 2.0,
        "bad2_noc": 25.0, "bad3_noc": 25.0, "bad4_noc": 0.0, "bad5_noc": 0.0, "epe_noc": 1.5,
    })


def test_kitti2015_background_foreground():
    values = metrics.kitti2015_tally(PRED, GT, OBJ_MAP).values()
    assert values == pytest.approx({"d1_all": 20.0, "d1_bg": 0.0, "d1_fg": 100 / 3})
    gt_noc = GT.copy()
    gt_noc[0, 1] = 0  # the only D1 outlier (a foreground pixel) is occluded
    with_noc = metrics.kitti2015_tally(PRED, GT, OBJ_MAP, gt_noc=gt_noc).values()
    assert with_noc == pytest.approx({"d1_all": 20.0, "d1_bg": 0.0, "d1_fg": 100 / 3,
                                      "d1_all_noc": 0.0, "d1_bg_noc": 0.0, "d1_fg_noc": 0.0})
    no_foreground = metrics.kitti2015_tally(PRED, GT, np.zeros_like(OBJ_MAP)).values()
    assert math.isnan(no_foreground["d1_fg"]) and no_foreground["d1_bg"] == pytest.approx(20.0)


def test_kitti_tallies_without_the_optional_ground_truth():
    """No object map: D1-all only; no disp_noc: the all-pixel metrics only."""
    assert metrics.kitti2015_tally(PRED, GT).values() == pytest.approx({"d1_all": 20.0})
    assert metrics.kitti2015_tally(PRED, GT, gt_noc=GT).values() == pytest.approx({"d1_all": 20.0, "d1_all_noc": 20.0})
    assert metrics.kitti2012_tally(PRED, None, GT).values() == pytest.approx(
        {"bad2_all": 40.0, "bad3_all": 40.0, "bad4_all": 0.0, "bad5_all": 0.0, "epe_all": 2.0})


def test_eth3d_and_middlebury_on_nocc_mask():
    nocc = np.array([[1, 1, 0, 1], [1, 1, 1, 0]], bool)  # leaves 1, 10, 50: errors 0.5, 4, 0
    assert metrics.eth3d_tally(PRED, GT).values() == pytest.approx({"bad1": 60.0, "bad2": 40.0})
    assert metrics.eth3d_tally(PRED, GT, nocc).values() == pytest.approx({"bad1": 100 / 3, "bad2": 100 / 3})
    assert metrics.middlebury_tally(PRED, GT, nocc).values() == pytest.approx({"bad2": 100 / 3})


def test_tally_merge_refuses_a_clash():
    tally = metrics.standard_tally(PRED, GT)
    with pytest.raises(ValueError, match="twice"):
        tally.merge(metrics.standard_tally(PRED, GT))
    merged = tally.merge(metrics.middlebury_tally(PRED, GT, np.ones_like(GT, bool)))
    assert merged.values()["bad2"] == merged.values()["thres2"]


def _single_pixel_image(size: int, gt_value: float, error: float) -> ErrorTally:
    gt = np.zeros(size)
    gt[0] = gt_value
    return metrics.standard_tally(gt + error * (gt > 0), gt)


def test_accumulator_per_image_mean_and_pixel_weighted():
    acc = MetricAccumulator()
    acc.add(metrics.standard_tally(PRED, GT), "a")  # 5 valid of 8, epe 2, 2 pixels > 2 px
    acc.add(_single_pixel_image(20, 50.0, 10.0), "b")  # 1 valid of 20 = 5 %: skipped per image
    values_c = acc.add(metrics.standard_tally(np.array([21.0, 0.0, 3.0, 0.0]), np.array([20.0, 0.0, 6.0, 0.0])), "c")
    assert values_c["epe"] == pytest.approx(2.0) and values_c["thres2"] == pytest.approx(50.0)
    assert acc.n_images == 2
    mean = acc.per_image_mean()
    assert mean["epe"] == pytest.approx(2.0)
    assert mean["thres2"] == pytest.approx(45.0)
    pooled = acc.pixel_weighted()
    assert pooled["epe"] == pytest.approx((10 + 10 + 4) / 8)
    assert pooled["thres2"] == pytest.approx(100 * 4 / 8)
    summary = acc.summary()
    assert summary["n_images"] == 2 and summary["n_skipped"] == 1
    assert summary["epe"] == mean["epe"] and summary["pixel_weighted"] == pooled
    assert acc.names == ["a", "b", "c"]


def test_accumulator_skips_empty_regions_per_metric():
    acc = MetricAccumulator(min_valid_fraction=0.0)
    acc.add(metrics.kitti2015_tally(PRED, GT, OBJ_MAP))
    acc.add(metrics.kitti2015_tally(PRED, GT, np.zeros_like(OBJ_MAP)))
    assert acc.is_counted(acc.tallies[1])
    assert acc.per_image_mean()["d1_fg"] == pytest.approx(100 / 3)
    assert acc.per_image_mean()["d1_bg"] == pytest.approx((0.0 + 20.0) / 2)
    empty = MetricAccumulator()
    assert empty.per_image_mean() == {} and empty.summary()["n_images"] == 0
