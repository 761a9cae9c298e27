"""Channel attention blocks: SE, edge-enhanced SE (ESE, SPECNet §3.5) and ECA (U-Net-ECA §3.1)."""

from __future__ import annotations

import math

import torch
from torch import nn


class SqueezeExcitation(nn.Module):
    """SE (Hu et al. 2018): w = σ(FC₂(ReLU(FC₁(GAP(x))))), output x · w per channel."""

    def __init__(self, channels: int, reduction: int = 16, min_hidden: int = 4):
        super().__init__()
        hidden = max(min_hidden, channels // reduction)
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.fc2 = nn.Conv2d(hidden, channels, 1)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid channel weights z_se [B, C, 1, 1]."""
        s = x.mean(dim=(2, 3), keepdim=True)
        return self.fc2(torch.relu(self.fc1(s)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(self.logits(x))


class EdgeEnhancedSE(nn.Module):
    """Edge-enhanced squeeze-and-excitation (ESE), our reading of SPECNet §3.5 / Fig. 6.

    The seed gives only prose (no equations, no public code): "the original SE mechanism
    compresses the input feature map into a global feature representation through adaptive
    average pooling, then generates channel weights via fully connected layers and ReLU
    activations [...] sigmoid. The edge-guided module extracts and refines edge features through
    3×3 convolutions and forms a global edge representation via adaptive average pooling. [...]
    the edge features are fused with the SE weights to generate comprehensive attention weights."
    The introduction adds that the edge response is fused "via weighted summation".

    Our reading, per decoder stage with C channels and r = ``reduction``:

    * SE branch:   z_se = FC₂(ReLU(FC₁(GAP(x))))                       [B, C, 1, 1]
    * edge branch: e = Conv3×3(ReLU(BN(Conv3×3(x, C -> C/r))), C/r -> C) (local edge features
      at full resolution), z_edge = GAP(e)                             [B, C, 1, 1]
    * fusion:      w = σ(z_se + γ · z_edge), a weighted sum in logit space with a learnable
      per-channel γ (initialised to 1), output x · w.

    The edge branch sees the full-resolution feature map, so channels whose local (3×3)
    responses are strong on boundaries get a different weight than GAP alone would give.
    Without the edge branch (γ = 0) the block is exactly SE.
    """

    def __init__(self, channels: int, reduction: int = 16, min_hidden: int = 4):
        super().__init__()
        hidden = max(min_hidden, channels // reduction)
        self.se = SqueezeExcitation(channels, reduction, min_hidden)
        self.edge = nn.Sequential(
            nn.Conv2d(channels, hidden, 3, padding=1, bias=False),
            nn.BatchNorm2d(hidden),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, 3, padding=1),
        )
        self.gamma = nn.Parameter(torch.ones(1, channels, 1, 1))

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """Fused attention weights w ∈ (0, 1), shape [B, C, 1, 1]."""
        z_edge = self.edge(x).mean(dim=(2, 3), keepdim=True)
        return torch.sigmoid(self.se.logits(x) + self.gamma * z_edge)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.weights(x)


def eca_kernel_size(channels: int, gamma: float = 2.0, b: float = 1.0) -> int:
    """ECA adaptive kernel k = |log2(C)/γ + b/γ| truncated, bumped to the next odd number.

    γ=2, b=1: C ≤ 64 -> 3, 128..1024 -> 5 (C=32 also gives 3).
    """
    t = int(abs((math.log2(channels) + b) / gamma))
    return t if t % 2 else t + 1


class ECA(nn.Module):
    """Efficient channel attention (Wang et al. 2020): w = σ(Conv1d_k(GAP(x))) across channels."""

    def __init__(self, channels: int, gamma: float = 2.0, b: float = 1.0):
        super().__init__()
        self.kernel_size = eca_kernel_size(channels, gamma, b)
        self.conv = nn.Conv1d(1, 1, self.kernel_size, padding=self.kernel_size // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x.mean(dim=(2, 3))                                # [B, C]
        w = torch.sigmoid(self.conv(s.unsqueeze(1))).squeeze(1)  # local cross-channel interaction
        return x * w[:, :, None, None]
