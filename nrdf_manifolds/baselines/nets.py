r"""The network the gradient-prediction, flow-matching and score-based baselines share.

The NRDF paper trains its gradient-prediction and FM-Grad baselines with "the same network
architecture as GFPose" (supplementary, "Distance v/s gradient prediction"), and GFPose-Q / -A
are GFPose itself. That architecture (Ci et al., CVPR 2023; public code Embracing/GFPose, commit
8ca1ef3cfb8809b7bd208f731774ebc5ab996318, ``ScoreModelFC_Adv``) is a residual MLP whose every
layer adds a projection of a time embedding:

.. math::
    h_0 = \phi(\mathrm{GN}(W_0 x + U_0 e(t))), \qquad
    h_{b} = h_{b-1} + \phi(\mathrm{GN}(W_{b,2}\,\phi(\mathrm{GN}(W_{b,1} h_{b-1} + U_{b,1} e(t))) + U_{b,2} e(t))),

output :math:`W_\text{out} h_B`, with :math:`\phi` = SiLU, GN = group normalisation (32 groups:
per sample, so a pose's output never depends on its batch), dropout after every activation, and
:math:`e(t)` a sinusoidal embedding of :math:`999\,t` followed by a dense layer and SiLU
(GFPose's sub-VP configuration uses the positional embedding). GFPose: hidden 1024, embedding
512, 2 blocks, dropout 0.25. Without time (``embed = 0``) the :math:`U e(t)` terms are absent.
GFPose's condition branch (2-D keypoints) is left out: every baseline here is unconditional
(GFPose trained with the condition masked is the :math:`\emptyset`-conditioned prior the NRDF
paper uses).
"""

from __future__ import annotations

import math
from typing import List, Optional

import torch
from torch import nn

from ..errors import InputError

__all__ = ["ResidualMLP", "timestep_embedding"]


def timestep_embedding(t: torch.Tensor, dim: int, max_positions: float = 10_000.0) -> torch.Tensor:
    r"""``(B, dim)`` sinusoidal embedding of times ``t (B,)`` in ``[0, 1]``, scaled to
    :math:`999\,t` (1000 discrete scales): :math:`[\sin(s\,\omega_i), \cos(s\,\omega_i)]` with
    :math:`\omega_i = M^{-i/(d/2 - 1)}`, ``M = max_positions`` (Vaswani et al.; DDPM)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_positions) * torch.arange(half, dtype=t.dtype, device=t.device) / max(half - 1, 1))
    arg = (999.0 * t)[:, None] * freqs[None, :]
    emb = torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1)
    if dim % 2:
        emb = nn.functional.pad(emb, (0, 1))
    return emb


class ResidualMLP(nn.Module):
    """GFPose's residual MLP (module docstring): ``forward(x (B, in_dim), t (B,) or None) ->
    (B, out_dim)``.

    Args:
        in_dim, out_dim: input and output sizes.
        hidden: width ``H`` (a multiple of 32, the group count).
        blocks: residual blocks of two layers each.
        embed: time-embedding width; 0 for a network without time input.
        dropout: after every activation (GFPose 0.25).
    """

    def __init__(self, in_dim: int, out_dim: int, *, hidden: int = 512, blocks: int = 2, embed: int = 0, dropout: float = 0.0) -> None:
        super().__init__()
        if hidden < 32 or hidden % 32:
            raise InputError(f"hidden should be a positive multiple of 32 (the group count), got {hidden}")
        if blocks < 0 or embed < 0 or not 0 <= dropout < 1:
            raise InputError(f"blocks and embed should be >= 0 and dropout in [0, 1), got {blocks}, {embed}, {dropout}")
        self.in_dim, self.out_dim, self.hidden, self.blocks, self.embed = int(in_dim), int(out_dim), int(hidden), int(blocks), int(embed)
        self.act = nn.SiLU()
        self.drop = nn.Dropout(dropout)
        n_layers = 1 + 2 * self.blocks
        self.dense = nn.ModuleList([nn.Linear(self.in_dim if i == 0 else self.hidden, self.hidden) for i in range(n_layers)])
        self.norms = nn.ModuleList([nn.GroupNorm(32, self.hidden) for _ in range(n_layers)])
        if self.embed:
            self.time = nn.Sequential(nn.Linear(self.embed, self.embed), nn.SiLU())
            self.time_proj = nn.ModuleList([nn.Linear(self.embed, self.hidden) for _ in range(n_layers)])
        self.out = nn.Linear(self.hidden, self.out_dim)

    def _layer(self, i: int, h: torch.Tensor, temb: Optional[torch.Tensor]) -> torch.Tensor:
        z = self.dense[i](h)
        if temb is not None:
            z = z + self.time_proj[i](temb)
        return self.drop(self.act(self.norms[i](z)))

    def forward(self, x: torch.Tensor, t: Optional[torch.Tensor] = None) -> torch.Tensor:
        if x.dim() != 2 or x.shape[-1] != self.in_dim:
            raise InputError(f"input should be (B, {self.in_dim}), got {tuple(x.shape)}")
        temb = None
        if self.embed:
            if t is None or t.shape != x.shape[:1]:
                raise InputError(
                    f"this network is time-conditioned: t should be ({x.shape[0]},), got {None if t is None else tuple(t.shape)}"
                )
            temb = self.time(timestep_embedding(t.to(x.dtype), self.embed))
        elif t is not None:
            raise InputError("this network takes no time input")
        h = self._layer(0, x, temb)
        for b in range(self.blocks):
            h = h + self._layer(2 + 2 * b, self._layer(1 + 2 * b, h, temb), temb)
        return self.out(h)

    def extra_repr(self) -> str:
        parts: List[str] = [
            f"in={self.in_dim}",
            f"out={self.out_dim}",
            f"hidden={self.hidden}",
            f"blocks={self.blocks}",
            f"embed={self.embed}",
        ]
        return ", ".join(parts)
