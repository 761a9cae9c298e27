"""Haar wavelet transform (one level, orthonormal) and the HWD downsampling block.

Written by hand (slicing) because no installed library offers a differentiable 2-D DWT in torch.
With a, b, c, d the four polyphase components of each 2×2 patch
(``a = x[..., 0::2, 0::2]``, ``b = x[..., 0::2, 1::2]``, ``c = x[..., 1::2, 0::2]``,
``d = x[..., 1::2, 1::2]``)::

    LL = (a + b + c + d) / 2      LH = (a + b - c - d) / 2
    HL = (a - b + c - d) / 2      HH = (a - b - c + d) / 2

The 4×4 matrix is orthonormal, so the transform preserves energy (sum of squares) and is
inverted by ``haar_idwt``. Odd heights/widths are zero-padded at the bottom/right first, so
the output is ceil(H/2) × ceil(W/2), like ceil-mode max pooling.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def haar_dwt(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One-level 2-D Haar DWT of ``x`` [..., H, W] -> (LL, LH, HL, HH), each [..., ceil(H/2), ceil(W/2)]."""
    h, w = x.shape[-2:]
    if h % 2 or w % 2:
        x = F.pad(x, (0, w % 2, 0, h % 2))
    a = x[..., 0::2, 0::2]
    b = x[..., 0::2, 1::2]
    c = x[..., 1::2, 0::2]
    d = x[..., 1::2, 1::2]
    ll = (a + b + c + d) * 0.5
    lh = (a + b - c - d) * 0.5
    hl = (a - b + c - d) * 0.5
    hh = (a - b - c + d) * 0.5
    return ll, lh, hl, hh


def haar_idwt(ll: torch.Tensor, lh: torch.Tensor, hl: torch.Tensor, hh: torch.Tensor,
              size: tuple[int, int] | None = None) -> torch.Tensor:
    """Inverse of :func:`haar_dwt`; ``size`` = original (H, W) crops the padding of odd sizes."""
    a = (ll + lh + hl + hh) * 0.5
    b = (ll + lh - hl - hh) * 0.5
    c = (ll - lh + hl - hh) * 0.5
    d = (ll - lh - hl + hh) * 0.5
    *lead, h2, w2 = ll.shape
    out = ll.new_empty(*lead, 2 * h2, 2 * w2)
    out[..., 0::2, 0::2] = a
    out[..., 0::2, 1::2] = b
    out[..., 1::2, 0::2] = c
    out[..., 1::2, 1::2] = d
    if size is not None:
        out = out[..., : size[0], : size[1]]
    return out


class HaarDownsample(nn.Module):
    """HWD block (Xu et al. 2023): Haar DWT -> concat [LL, LH, HL, HH] (4C) -> 1×1 conv + BN + ReLU.

    Halves H and W (ceil) while keeping the high-frequency sub-bands that pooling throws away.
    """

    def __init__(self, in_ch: int, out_ch: int | None = None):
        super().__init__()
        out_ch = in_ch if out_ch is None else out_ch
        self.proj = nn.Sequential(
            nn.Conv2d(4 * in_ch, out_ch, 1, bias=False),
            nn.BatchNorm2d(out_ch),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(torch.cat(haar_dwt(x), dim=1))
