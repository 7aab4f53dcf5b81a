"""The baselines' action heads (paper, "Baselines and Ablations"):

- `MLPHead`: direct regression. The encoder's pooled feature, concatenated with the
  previous-action state, through an MLP to the H x 3 chunk; masked mean-squared error
  against the normalized target chunk.
- `FlowHead`: a GR00T N1-style generative head. A diffusion transformer over the state
  token and H noisy action tokens: each block self-attention, then cross-attention to
  the vision-language tokens, then an FFN, each behind an adaptive LayerNorm conditioned
  on the flow time (adaLN-zero, as DiT). Flow matching with the project's convention
  (DESIGN.md: x_tau = (1 - tau) A + tau eps, velocity target eps - A, integrated from
  tau = 1 to 0), flow time drawn from GR00T's Beta(1.5, 1) (more weight on the noisy end),
  and GR00T's 4 Euler steps at inference."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from endolift.policy.action_expert import time_embedding


@dataclass(frozen=True)
class HeadConfig:
    kind: str = "mlp"               # "mlp" (regression) or "flow" (GR00T-style DiT, flow matching)
    width: int = 256                # MLP hidden width, or the DiT's token width
    depth: int = 3                  # MLP hidden layers, or DiT blocks
    heads: int = 4                  # DiT attention heads
    horizon: int = 32               # H
    action_dim: int = 3
    state_dim: int = 3              # the previous action, normalized (the paper's inputs)
    euler_steps: int = 4            # flow head at inference (GR00T N1: 4)
    time_beta: tuple[float, float] = (1.5, 1.0)     # flow-time distribution Beta(a, b) in training


def _masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(pred.dtype)[..., None]
    return ((pred - target) ** 2 * m).sum() / (m.sum() * pred.shape[-1]).clamp(min=1)


class MLPHead(nn.Module):
    def __init__(self, cfg: HeadConfig, feature_dim: int):
        super().__init__()
        self.cfg = cfg
        layers, d = [], feature_dim + cfg.state_dim
        for _ in range(cfg.depth):
            layers += [nn.Linear(d, cfg.width), nn.GELU()]
            d = cfg.width
        layers.append(nn.Linear(d, cfg.horizon * cfg.action_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, feature: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        out = self.net(torch.cat([feature, state], dim=-1))
        return torch.tanh(out).view(-1, self.cfg.horizon, self.cfg.action_dim)     # normalized actions in [-1, 1]

    def loss(self, feature, state, target, mask, generator=None) -> torch.Tensor:
        return _masked_mse(self(feature, state), target, mask)

    def sample(self, feature, state, x1=None) -> torch.Tensor:
        return self(feature, state)


class _DiTBlock(nn.Module):
    def __init__(self, width: int, heads: int, context_dim: int):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(width, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(width, heads, batch_first=True, kdim=context_dim, vdim=context_dim)
        self.ffn = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(approximate="tanh"), nn.Linear(4 * width, width))
        self.ada = nn.Linear(width, 9 * width)      # shift, scale, gate for each of the three sublayers
        nn.init.zeros_(self.ada.weight)             # adaLN-zero: each block starts as the identity
        nn.init.zeros_(self.ada.bias)

    def forward(self, x, cond, context, context_pad):
        mods = self.ada(cond).unsqueeze(1).chunk(9, dim=-1)

        def norm(y, k):
            return F.layer_norm(y, (y.shape[-1],)) * (1 + mods[3 * k + 1]) + mods[3 * k]

        h = norm(x, 0)
        x = x + mods[2] * self.self_attn(h, h, h, need_weights=False)[0]
        h = norm(x, 1)
        x = x + mods[5] * self.cross_attn(h, context, context, key_padding_mask=context_pad, need_weights=False)[0]
        return x + mods[8] * self.ffn(norm(x, 2))


class FlowHead(nn.Module):
    def __init__(self, cfg: HeadConfig, context_dim: int):
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.state_in = nn.Linear(cfg.state_dim, w)
        self.action_in = nn.Linear(cfg.action_dim, w)
        self.positions = nn.Parameter(torch.zeros(1, cfg.horizon + 1, w))
        nn.init.normal_(self.positions, std=0.02)
        self.time_mlp = nn.Sequential(nn.Linear(w, w), nn.SiLU(), nn.Linear(w, w))
        self.blocks = nn.ModuleList(_DiTBlock(w, cfg.heads, context_dim) for _ in range(cfg.depth))
        self.out = nn.Linear(w, cfg.action_dim)

    def velocity(self, x_tau, tau, state, context, context_pad):
        tokens = torch.cat([self.state_in(state)[:, None], self.action_in(x_tau)], dim=1) + self.positions
        cond = self.time_mlp(time_embedding(tau, self.cfg.width))
        for block in self.blocks:
            tokens = block(tokens, cond, context, context_pad)
        return self.out(F.layer_norm(tokens[:, 1:], (tokens.shape[-1],)))

    def loss(self, context, state, target, mask, generator=None, context_pad=None) -> torch.Tensor:
        b = target.shape[0]
        eps = torch.randn(target.shape, generator=generator).to(target)
        a, bb = self.cfg.time_beta
        u = torch.rand(b, generator=generator).to(target)
        # Beta(a, 1) by inverse CDF (u^(1/a)) when b = 1; otherwise torch's sampler
        tau = u ** (1.0 / a) if bb == 1.0 else torch.distributions.Beta(a, bb).sample((b,)).to(target)
        x_tau = (1 - tau)[:, None, None] * target + tau[:, None, None] * eps
        v = self.velocity(x_tau, tau, state, context, context_pad)
        return _masked_mse(v, eps - target, mask)

    def sample(self, context, state, x1, context_pad=None) -> torch.Tensor:
        """Euler from tau = 1 (x1, the noise) to 0."""
        x, n = x1, self.cfg.euler_steps
        for k in range(n):
            tau = torch.full((x.shape[0],), 1.0 - k / n, dtype=x.dtype, device=x.device)
            x = x - self.velocity(x, tau, state, context, context_pad) / n
        return x
