"""The paper's plug-in study (Sec. "Universality", Tabs. "acv", "acv_performance", "vs_cascade"):
ACV and Fast-ACV composed into GwcNet and PSMNet, and the ACV ablations.

Every model here is a :class:`~acvstereo.models.cost_volume_net.CostVolumeNet` whose cost volume
stage is swapped: GwcNet's combined volume (or PSMNet's concatenation volume) becomes an
:class:`AttentionConcatVolume` or a :class:`FastAttentionConcatVolume`; aggregation and prediction
stay the host's, with fewer hourglasses where the paper removes them.

* ``gwc_acv_{0,1,2,3}``: GwcNet features + ACV (paper's 16-wide attention branch) + ACVNet's
  aggregation with that many hourglasses. ``gwc_acv_2`` is ACVNet as in the paper (the
  architecture of ``acvnet_small``). The paper says the aggregation stays GwcNet's, but its counts
  (ACVNet = Gwc-acv-2 = 6.22 M, a step of 1.18 M per hourglass) are those of ACVNet's hourglass
  with window attention, which is used here.
* ``gwcnet_acv`` = ``gwc_att_hg_s`` = ``gwc_acv_3`` (the paper's tables give them identical numbers).
* ``gwc_att_hg``: the same architecture with an unsupervised attention (``supervise_attention`` is
  False: the attention estimate is not among the training outputs).
* ``gwc_att``: the MAPM volume averaged over groups is the attention (no attention branch).
* ``psmnet_acv``: PSMNet + ACV (attention from the 320-channel SPP features), PSMNet aggregation.
* ``gwcnet_fast_acv`` / ``psmnet_fast_acv``: Fast-ACV (K = 24 of 48 hypotheses) and one host
  hourglass ("our Fast-ACV ... only needs an hourglass network for aggregation").
"""
from __future__ import annotations

from functools import partial

from ..modules.acv_volume import AttentionConcatVolume
from ..modules.disparity_prediction import HypothesisPrediction, SoftArgminPrediction
from ..modules.fast_acv_volume import FastAttentionConcatVolume
from ..modules.stereo_features import MATCHING_CHANNELS
from .cost_volume_net import CostVolumeNet
from .gwcnet import check_max_disp, gwc_network
from .psmnet import PSM_FEATURE_CHANNELS, psm_network
from .registration import register_model

__all__ = [
    "gwc_acv", "gwcnet_acv", "gwc_att", "gwc_att_hg", "gwc_att_hg_s", "psmnet_acv",
    "gwcnet_fast_acv", "psmnet_fast_acv",
]

ACV_CONCAT_CHANNELS = 32  # paper: N_c = 32 "as PSMNet"
FAST_ACV_HOURGLASSES = 1


def gwc_acv(
    num_hourglasses: int, *, max_disp: int = 192, attention_only: bool = False,
    freeze_attention: bool = False, refine: bool = True, supervise_attention: bool = True,
) -> CostVolumeNet:
    """GwcNet with its combined volume replaced by the ACV and ``num_hourglasses`` ACVNet hourglasses."""
    check_max_disp(max_disp, 64)  # window attention: D/4 levels, halved twice, in windows of 4
    return gwc_network(
        volume=AttentionConcatVolume(max_disp // 4, refine=refine), concat_channels=ACV_CONCAT_CHANNELS,
        num_hourglasses=num_hourglasses, window_attention=True, prediction=SoftArgminPrediction(max_disp),
        max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention,
        supervise_attention=supervise_attention,
    )


for _count in range(4):
    register_model(
        f"gwc_acv_{_count}", input_multiple=16,
        description=f"Gwc-acv-{_count}: GwcNet + ACV with {_count} aggregation hourglasses",
    )(partial(gwc_acv, _count))


@register_model("gwcnet_acv", input_multiple=16)
def gwcnet_acv(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """Gwc+ACV (= Gwc-acv-3 = Gwc-att-hg-s, 7.40 M params in the paper)."""
    return gwc_acv(3, max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention)


@register_model("gwc_att_hg_s", input_multiple=16)
def gwc_att_hg_s(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """Gwc-att-hg-s: attention from the MAPM volume through an hourglass, supervised."""
    return gwc_acv(3, max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention)


@register_model("gwc_att_hg", input_multiple=16)
def gwc_att_hg(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """Gwc-att-hg: as Gwc-att-hg-s, but the attention is not supervised."""
    return gwc_acv(3, max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention,
                   supervise_attention=False)


@register_model("gwc_att", input_multiple=16)
def gwc_att(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """Gwc-att: the group-averaged MAPM volume filters the concatenation volume (no attention branch)."""
    return gwc_acv(3, max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention,
                   refine=False, supervise_attention=False)


@register_model("psmnet_acv", input_multiple=16)
def psmnet_acv(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """PSM+ACV (5.53 M params in the paper): PSMNet with its concatenation volume replaced by the ACV."""
    check_max_disp(max_disp, 64)
    return psm_network(
        volume=AttentionConcatVolume(max_disp // 4), prediction=SoftArgminPrediction(max_disp),
        max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention,
        supervise_attention=True,
    )


def _check_fast(max_disp: int, k: int) -> None:
    check_max_disp(max_disp, 32)  # the attention hourglass halves the D/8 levels twice
    if k % 4 or not 4 <= k <= max_disp // 4:
        raise ValueError(f"k must be a multiple of 4 between 4 and max_disp/4 = {max_disp // 4}, got {k}")


@register_model("gwcnet_fast_acv", input_multiple=32)
def gwcnet_fast_acv(
    *, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False, k: int = 24,
) -> CostVolumeNet:
    """Gwc+Fast-ACV (5.35 M params in the paper): Fast-ACV from the 320-channel GwcNet features, one
    GwcNet hourglass."""
    _check_fast(max_disp, k)
    return gwc_network(
        volume=FastAttentionConcatVolume(max_disp // 4, MATCHING_CHANNELS, source="matching", k=k),
        concat_channels=ACV_CONCAT_CHANNELS, num_hourglasses=FAST_ACV_HOURGLASSES,
        prediction=HypothesisPrediction(), input_multiple=32, max_disp=max_disp,
        attention_only=attention_only, freeze_attention=freeze_attention, supervise_attention=True,
    )


@register_model("psmnet_fast_acv", input_multiple=32)
def psmnet_fast_acv(
    *, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False, k: int = 24,
) -> CostVolumeNet:
    """PSM+Fast-ACV (4.52 M params in the paper): Fast-ACV from PSMNet's 32-channel output features,
    one PSMNet hourglass."""
    _check_fast(max_disp, k)
    return psm_network(
        volume=FastAttentionConcatVolume(max_disp // 4, PSM_FEATURE_CHANNELS, source="concat", k=k),
        num_hourglasses=FAST_ACV_HOURGLASSES, prediction=HypothesisPrediction(), input_multiple=32,
        max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention,
        supervise_attention=True,
    )
