"""PSMNet (Chang & Chen, CVPR 2018), stacked-hourglass version: SPP features, concatenation volume
(32-channel features), three PSMNet hourglasses with cumulative heads; and PSMNet-VAP (paper Tab.
"vap"). ``psm_network`` assembles the PSMNet family for the plug-ins.
"""
from __future__ import annotations

from torch import nn

from ..modules.aggregation import PSMAggregation
from ..modules.baseline_volumes import ConcatenationVolume
from ..modules.disparity_prediction import SoftArgminPrediction, VAPPrediction
from ..modules.stereo_features import ResNetStereoFeatures
from .cost_volume_net import CostVolumeNet
from .gwcnet import check_max_disp, deep_supervision_weights
from .registration import register_model

__all__ = ["psm_network", "psmnet", "psmnet_vap"]

PSM_FEATURE_CHANNELS = 32


def psm_network(
    *, volume: nn.Module, num_hourglasses: int = 3, prediction: nn.Module, input_multiple: int = 16,
    max_disp: int, **modes,
) -> CostVolumeNet:
    """A PSMNet-family network: SPP features (32-channel ``concat``), ``volume`` (64 channels),
    PSMNet aggregation with ``num_hourglasses``, ``prediction``."""
    return CostVolumeNet(
        ResNetStereoFeatures(PSM_FEATURE_CHANNELS, spp=True),
        volume,
        PSMAggregation(2 * PSM_FEATURE_CHANNELS, PSM_FEATURE_CHANNELS, num_hourglasses),
        prediction,
        input_multiple=input_multiple, max_disp=max_disp,
        output_weights=deep_supervision_weights(num_hourglasses), **modes,
    )


def _psmnet(max_disp: int, prediction: nn.Module, attention_only: bool, freeze_attention: bool) -> CostVolumeNet:
    check_max_disp(max_disp, 16)
    return psm_network(
        volume=ConcatenationVolume(max_disp // 4), prediction=prediction, max_disp=max_disp,
        attention_only=attention_only, freeze_attention=freeze_attention,
    )


@register_model("psmnet", input_multiple=16)
def psmnet(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """PSMNet baseline (5.22 M params in the paper): SPP features, concat volume, 3 hourglasses."""
    return _psmnet(max_disp, SoftArgminPrediction(max_disp), attention_only, freeze_attention)


@register_model("psmnet_vap", input_multiple=16)
def psmnet_vap(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> CostVolumeNet:
    """PSMNet-VAP: PSMNet with Volume Attention Propagation on the up-sampled volumes."""
    return _psmnet(max_disp, VAPPrediction(max_disp), attention_only, freeze_attention)
