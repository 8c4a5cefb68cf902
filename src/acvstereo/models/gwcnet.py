"""GwcNet (Guo et al., CVPR 2019), GwcNet-gc: group-wise correlation (40 groups) + concatenation
(12-channel features → 24 channels) volume, three stacked hourglasses, four outputs in training;
and GwcNet-VAP (paper Tab. "vap"). ``gwc_network`` assembles the GwcNet family for the plug-ins.
"""
from __future__ import annotations

from torch import nn

from ..modules.aggregation import StackedHourglassAggregation
from ..modules.baseline_volumes import CombinedVolume
from ..modules.disparity_prediction import SoftArgminPrediction, VAPPrediction
from ..modules.stereo_features import ResNetStereoFeatures
from .cost_volume_net import CostVolumeNet
from .registration import register_model

__all__ = ["gwc_network", "deep_supervision_weights", "check_max_disp", "gwcnet", "gwcnet_vap"]

GWC_GROUPS = 40
GWC_CONCAT_CHANNELS = 12
AGGREGATION_CHANNELS = 32


def deep_supervision_weights(count: int) -> tuple[float, ...]:
    """Released GwcNet/PSMNet/ACVNet loss weights for ``count`` outputs, last (final) output last:
    ``(..., 0.5, 0.5, 0.7, 1.0)``."""
    return ((0.5,) * count + (0.7, 1.0))[-count:] if count else ()


def check_max_disp(max_disp: int, multiple: int) -> None:
    """``ValueError`` unless ``max_disp`` is a positive multiple of ``multiple``."""
    if max_disp <= 0 or max_disp % multiple:
        raise ValueError(f"max_disp must be a positive multiple of {multiple} for this model, got {max_disp}")


def gwc_network(
    *, volume: nn.Module, concat_channels: int, num_hourglasses: int = 3, window_attention: bool = False,
    prediction: nn.Module, input_multiple: int = 16, max_disp: int, **modes,
) -> CostVolumeNet:
    """A GwcNet-family network: GwcNet features, ``volume`` (whose channels must be 64), GwcNet/ACVNet
    aggregation with ``num_hourglasses``, ``prediction``. ``modes``: attention_only,
    freeze_attention, supervise_attention."""
    return CostVolumeNet(
        ResNetStereoFeatures(concat_channels),
        volume,
        StackedHourglassAggregation(
            2 * AGGREGATION_CHANNELS, AGGREGATION_CHANNELS, num_hourglasses, window_attention=window_attention
        ),
        prediction,
        input_multiple=input_multiple, max_disp=max_disp,
        output_weights=deep_supervision_weights(num_hourglasses + 1), **modes,
    )


def _gwcnet(max_disp: int, prediction: nn.Module, attention_only: bool, freeze_attention: bool) -> CostVolumeNet:
    check_max_disp(max_disp, 16)
    return gwc_network(
        volume=CombinedVolume(max_disp // 4, GWC_GROUPS), concat_channels=GWC_CONCAT_CHANNELS,
        prediction=prediction, max_disp=max_disp, attention_only=attention_only,
        freeze_attention=freeze_attention,
    )


@register_model("gwcnet", input_multiple=16)
def gwcnet(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """GwcNet-gc baseline (6.91 M params in the paper): combined volume, 3 hourglasses."""
    return _gwcnet(max_disp, SoftArgminPrediction(max_disp), attention_only, freeze_attention)


@register_model("gwcnet_vap", input_multiple=16)
def gwcnet_vap(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """GwcNet-VAP: GwcNet with Volume Attention Propagation on the up-sampled volumes."""
    return _gwcnet(max_disp, VAPPrediction(max_disp), attention_only, freeze_attention)
