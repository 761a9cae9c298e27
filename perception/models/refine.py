"""Residual refinement module (BASNet RRM / SPECNet §3.6).

A small encoder–decoder with 4 downsamplings that predicts a residual added to the coarse
logit map: ``refined = coarse + residual`` (all logits, no sigmoid).
BASNet: plain 3×3 convs and 2×2 ceil-mode max pooling.
SPECNet: Haar wavelet downsampling (HWD) instead of the poolings and dynamic convolution in the
transition convs — read as the input conv (1 -> C, entering the module) and the bridge conv
between its encoder and decoder.
"""

from __future__ import annotations

import torch
from torch import nn

from .blocks import ConvBNReLU, upsample_to
from .dynamic_conv import DynamicConv2d
from .haar import HaarDownsample


class RefineModule(nn.Module):
    """RRM on a 1-channel logit map [B, 1, H, W] -> refined logits [B, 1, H, W] (any H, W)."""

    def __init__(self, in_ch: int = 1, channels: int = 64, downsample: str = "pool",
                 dynamic: bool = False, num_kernels: int = 4, levels: int = 4):
        super().__init__()
        if downsample not in ("pool", "hwd"):
            raise ValueError(f"downsample must be 'pool' or 'hwd', got {downsample!r}")
        c = channels
        if dynamic:
            # Dynamic kernels in the transition convs; BN+ReLU follow the bridge conv like the others.
            self.conv0 = DynamicConv2d(in_ch, c, 3, num_kernels=num_kernels)
            bridge_conv = DynamicConv2d(c, c, 3, num_kernels=num_kernels)
        else:
            self.conv0 = nn.Conv2d(in_ch, c, 3, padding=1)
            bridge_conv = nn.Conv2d(c, c, 3, padding=1)
        self.enc = nn.ModuleList([ConvBNReLU(c, c) for _ in range(levels)])
        if downsample == "pool":
            self.down = nn.ModuleList([nn.MaxPool2d(2, 2, ceil_mode=True) for _ in range(levels)])
        else:
            self.down = nn.ModuleList([HaarDownsample(c) for _ in range(levels)])
        self.bridge = nn.Sequential(bridge_conv, nn.BatchNorm2d(c), nn.ReLU(inplace=True))
        self.dec = nn.ModuleList([ConvBNReLU(2 * c, c) for _ in range(levels)])
        self.out = nn.Conv2d(c, 1, 3, padding=1)

    def forward(self, coarse: torch.Tensor) -> torch.Tensor:
        hx = self.conv0(coarse)
        skips = []
        for enc, down in zip(self.enc, self.down):
            hx = enc(hx)
            skips.append(hx)
            hx = down(hx)
        hx = self.bridge(hx)
        for dec, skip in zip(self.dec, reversed(skips)):
            hx = dec(torch.cat((upsample_to(hx, skip), skip), dim=1))
        return coarse + self.out(hx)
