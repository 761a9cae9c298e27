"""SPECNet (seed 000 §3.1–3.6): BASNet + dynamic convolution + HWD + edge-enhanced SE.

Differences to BASNet, all switches of :class:`~perception.models.basnet.BASNet`:

* bridge: three dynamic convolutions (K kernels, softmax attention with temperature, eqs. 2–5);
* decoder: an ESE attention block after the three convs of every decoder stage;
* refine module: Haar wavelet downsampling (HWD) instead of its 4 max poolings, dynamic convs in
  its transition convs (input conv and bridge conv).

``specnet_lite`` is the CPU variant the project trains and ships: width 0.25 with every channel
count capped at 64, stem_stride 2 (the network runs at half resolution; outputs are still
resized to the input size). The cap keeps the deep 1/8–1/32 stages (most of the parameters) at
the width-0.125 size while the shallow, full-detail stages get twice the channels: 2.31 M
parameters (9.2 MB fp32), 1.30 GMACs at 224², 6.76 at 512². The earlier lite shape (width
0.125, no cap: 1.72 M, 0.40 GMACs) is ``create("specnet_lite", width=0.125, max_channels=None)``.
Full width: 109 M parameters (BASNet 87 M; the K=4 dynamic bridge holds 4 kernel banks), 98
GMACs at 224².
"""

from __future__ import annotations

from typing import Any

from . import register_model
from .basnet import BASNet

SPECNET_OPTIONS: dict[str, Any] = dict(bridge_conv="dynamic", decoder_attention="ese",
                                       refine_downsample="hwd", refine_dynamic=True)
LITE_OPTIONS: dict[str, Any] = dict(width=0.25, stem_stride=2, max_channels=64)


class SPECNet(BASNet):
    """SPECNet; same outputs as BASNet (8 logit maps, index 0 refined)."""

    name = "specnet"

    def __init__(self, width: float = 1.0, **kwargs):
        for key, value in SPECNET_OPTIONS.items():
            kwargs.setdefault(key, value)
        super().__init__(width=width, **kwargs)


class SPECNetLite(SPECNet):
    """SPECNet with the lite defaults (width 0.25, max_channels 64, stem_stride 2); overridable."""

    name = "specnet_lite"

    def __init__(self, width: float = LITE_OPTIONS["width"], **kwargs):
        for key, value in LITE_OPTIONS.items():
            if key != "width":
                kwargs.setdefault(key, value)
        super().__init__(width=width, **kwargs)


@register_model("specnet")
def specnet(width: float = 1.0, **kwargs) -> SPECNet:
    """SPECNet at the paper's structure for width 1.0."""
    return SPECNet(width=width, **kwargs)


@register_model("specnet_lite")
def specnet_lite(width: float = LITE_OPTIONS["width"], **kwargs) -> SPECNetLite:
    """Lite SPECNet for CPU inference (the project's shipped model)."""
    return SPECNetLite(width=width, **kwargs)
