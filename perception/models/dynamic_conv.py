"""Dynamic convolution (Chen et al. 2020; SPECNet §3.3, eqs. 2–5).

K kernels W̃_k, b̃_k are mixed per input by attention weights π_k(x)::

    y = g(W̃ᵀ x + b̃),   W̃ = Σ_k π_k(x) W̃_k,   b̃ = Σ_k π_k(x) b̃_k,
    0 ≤ π_k(x) ≤ 1,   Σ_k π_k(x) = 1.

π(x) = softmax(FC₂(ReLU(FC₁(GAP(x)))) / τ). The temperature τ starts high (≈30, near-uniform
π so all kernels train) and is annealed to 1 by the trainer with :func:`set_temperature`.
The activation g (BN + ReLU) is applied by the caller, as in the paper's block.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class DynamicConv2d(nn.Module):
    """Conv2d whose kernel and bias are an input-dependent convex mix of ``num_kernels`` kernels.

    Implemented as one grouped convolution over the batch (each sample gets its own aggregated
    kernel), so the cost beyond a plain conv is the K-way weight sum and a tiny MLP.
    """

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int = 3, stride: int = 1,
                 padding: int | None = None, dilation: int = 1, bias: bool = True,
                 num_kernels: int = 4, reduction: int = 4, temperature: float = 30.0):
        super().__init__()
        if num_kernels < 1:
            raise ValueError(f"num_kernels must be >= 1, got {num_kernels}")
        self.in_ch, self.out_ch, self.kernel_size = in_ch, out_ch, kernel_size
        self.stride, self.dilation = stride, dilation
        self.padding = dilation * (kernel_size - 1) // 2 if padding is None else padding
        self.num_kernels = num_kernels
        hidden = max(4, in_ch // reduction)
        self.fc1 = nn.Linear(in_ch, hidden)
        self.fc2 = nn.Linear(hidden, num_kernels)
        self.weight = nn.Parameter(torch.empty(num_kernels, out_ch, in_ch, kernel_size, kernel_size))
        self.bias = nn.Parameter(torch.empty(num_kernels, out_ch)) if bias else None
        # The temperature is a buffer so checkpoints and --resume keep the annealing state.
        self.register_buffer("temperature", torch.tensor(float(temperature)))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Each kernel initialised like ``nn.Conv2d`` (Kaiming uniform, a=√5)."""
        for k in range(self.num_kernels):
            nn.init.kaiming_uniform_(self.weight[k], a=math.sqrt(5))
        if self.bias is not None:
            fan_in = self.in_ch * self.kernel_size ** 2
            bound = 1.0 / math.sqrt(fan_in)
            nn.init.uniform_(self.bias, -bound, bound)

    def attention(self, x: torch.Tensor) -> torch.Tensor:
        """π(x) [B, K]: softmax over kernels of the squeezed input, at temperature τ."""
        z = self.fc2(torch.relu(self.fc1(x.mean(dim=(2, 3)))))
        return torch.softmax(z / self.temperature, dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        pi = self.attention(x)                                          # [B, K]
        weight = (pi.to(self.weight.dtype) @ self.weight.flatten(1))    # eq. 3
        weight = weight.view(b * self.out_ch, self.in_ch, self.kernel_size, self.kernel_size)
        bias = None if self.bias is None else (pi.to(self.bias.dtype) @ self.bias).flatten()  # eq. 4
        y = F.conv2d(x.reshape(1, b * c, h, w), weight.to(x.dtype),
                     None if bias is None else bias.to(x.dtype),
                     stride=self.stride, padding=self.padding, dilation=self.dilation, groups=b)
        return y.reshape(b, self.out_ch, y.shape[-2], y.shape[-1])

    def extra_repr(self) -> str:
        return (f"{self.in_ch}, {self.out_ch}, kernel_size={self.kernel_size}, stride={self.stride}, "
                f"padding={self.padding}, dilation={self.dilation}, K={self.num_kernels}, "
                f"temperature={float(self.temperature):g}")


class DynamicConvBNReLU(nn.Sequential):
    """DynamicConv2d + BatchNorm + ReLU (the paper's g)."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int = 3, dilation: int = 1,
                 num_kernels: int = 4, temperature: float = 30.0):
        super().__init__(
            DynamicConv2d(in_ch, out_ch, kernel_size, dilation=dilation,
                          num_kernels=num_kernels, temperature=temperature),
            nn.BatchNorm2d(out_ch),
            nn.ReLU(inplace=True),
        )


def set_temperature(model: nn.Module, temperature: float) -> int:
    """Set τ of every DynamicConv2d in ``model``; returns how many were set (0 for BASNet/U-Net)."""
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    n = 0
    for m in model.modules():
        if isinstance(m, DynamicConv2d):
            m.temperature.fill_(float(temperature))
            n += 1
    return n
