"""Small building blocks shared by the segmentation models (conv-BN-ReLU, ResNet BasicBlock).

Written by hand because torchvision cannot be installed beside the CPU torch build used here;
the BasicBlock keeps torchvision's parameter names (conv1, bn1, conv2, bn2, downsample.0/1) so a
local ResNet-34 state_dict can be loaded into the encoder (see ``checkpoint.load_backbone``).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval


def scale_channels(channels: int, width: float, minimum: int = 8, divisor: int = 8) -> int:
    """Channels ``channels * width`` rounded to a multiple of ``divisor`` and at least ``minimum``.

    Width 1.0 returns ``channels`` unchanged for the multiples of 8 all the papers use.
    """
    if width == 1.0:
        return int(channels)
    scaled = int(channels * width + divisor / 2) // divisor * divisor
    return max(minimum, scaled)


class ConvBNReLU(nn.Sequential):
    """k×k convolution (same padding, optional dilation/stride) + BatchNorm + ReLU."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int = 3, stride: int = 1,
                 dilation: int = 1, bias: bool = True):
        padding = dilation * (kernel_size - 1) // 2
        super().__init__(
            nn.Conv2d(in_ch, out_ch, kernel_size, stride=stride, padding=padding,
                      dilation=dilation, bias=bias),
            nn.BatchNorm2d(out_ch),
            nn.ReLU(inplace=True),
        )


class BasicBlock(nn.Module):
    """ResNet basic residual block: two 3×3 conv+BN, identity or 1×1 projection shortcut.

    A stride-2 block halves H and W rounding up (ceil(H/2)), like ceil-mode max pooling, so odd
    sizes stay aligned with the decoder.
    """

    expansion = 1

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False), nn.BatchNorm2d(out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


def res_layer(in_ch: int, out_ch: int, blocks: int, stride: int = 1) -> nn.Sequential:
    """``blocks`` BasicBlocks; the first one changes channels / stride (ResNet ``_make_layer``)."""
    layers = [BasicBlock(in_ch, out_ch, stride)]
    layers += [BasicBlock(out_ch, out_ch) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


def upsample_to(x: torch.Tensor, ref: torch.Tensor | tuple[int, int]) -> torch.Tensor:
    """Bilinear resize of ``x`` to the spatial size of ``ref`` (a tensor or an (H, W) tuple).

    Always by size, never by a fixed factor: the reference BASNet's ``scale_factor`` upsampling
    breaks on inputs not divisible by 32.
    """
    size = tuple(ref.shape[-2:]) if isinstance(ref, torch.Tensor) else tuple(ref)
    if tuple(x.shape[-2:]) == size:
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters (all, or only those with ``requires_grad``)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def fuse_for_inference(model: nn.Module, channels_last: bool = False) -> nn.Module:
    """Eval-mode copy of ``model`` with every Conv2d→BatchNorm2d pair folded into the conv.

    ``channels_last=True`` also stores the 4-D conv weights in NHWC order and sets
    ``copy.channels_last`` so :func:`perception.segmentation.inference.saliency` feeds NHWC
    input: oneDNN's fast path on CPU (lite SPECNet at 224², 2 idle cores: 43 -> 56-59 fps median;
    same outputs to 1e-5). The rank-5 kernel banks of DynamicConv2d stay as they are.

    Same outputs (up to float rounding) at lower CPU cost; for inference only: the copy's
    state_dict differs, so it cannot be saved as a checkpoint (``model.fused`` is True).
    Folds the pairs inside ``ConvBNReLU`` / any ``nn.Sequential`` and BasicBlock's bn1/bn2.
    A BatchNorm after a DynamicConv2d is folded into each of its K kernels: exact, because
    Σ π_k = 1 makes BN(Σ π_k W_k * x + Σ π_k b_k) = Σ π_k (s W_k) * x + Σ π_k (s (b_k − μ) + β).
    """
    from .dynamic_conv import DynamicConv2d

    fused = copy.deepcopy(model).eval()
    for module in fused.modules():
        if isinstance(module, nn.Sequential):
            for i in range(len(module) - 1):
                conv, bn = module[i], module[i + 1]
                if not isinstance(bn, nn.BatchNorm2d):
                    continue
                if type(conv) is nn.Conv2d:
                    module[i] = fuse_conv_bn_eval(conv, bn)
                    module[i + 1] = nn.Identity()
                elif isinstance(conv, DynamicConv2d):
                    _fold_bn_into_dynamic(conv, bn)
                    module[i + 1] = nn.Identity()
        if isinstance(module, BasicBlock):
            module.conv1 = fuse_conv_bn_eval(module.conv1, module.bn1)
            module.conv2 = fuse_conv_bn_eval(module.conv2, module.bn2)
            module.bn1, module.bn2 = nn.Identity(), nn.Identity()
    if channels_last:
        for p in fused.parameters():
            if p.dim() == 4:
                p.data = p.data.contiguous(memory_format=torch.channels_last)
    fused.fused = True
    fused.channels_last = bool(channels_last)
    return fused


@torch.no_grad()
def _fold_bn_into_dynamic(conv: nn.Module, bn: nn.BatchNorm2d) -> None:
    scale = (bn.weight if bn.affine else torch.ones_like(bn.running_var)) / torch.sqrt(
        bn.running_var + bn.eps)
    shift = bn.bias if bn.affine else torch.zeros_like(bn.running_mean)
    if conv.bias is None:
        conv.bias = nn.Parameter(conv.weight.new_zeros(conv.num_kernels, conv.out_ch))
    conv.weight.mul_(scale[None, :, None, None, None])
    conv.bias.copy_((conv.bias - bn.running_mean[None]) * scale[None] + shift[None])
