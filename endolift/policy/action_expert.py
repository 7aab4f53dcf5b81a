"""The latent-conditioned rectified-flow (LCRF) action expert, read top to bottom in
the order the data flows (openpi's pi0.py layout):

    helpers (AdaRMSNorm, attention, blocks) -> embed_suffix -> velocity -> posterior

Tokens: one previous-action state token s_t and H noisy action tokens x_tau, plus
learned chunk positions. Each block: self-attention over state/action tokens,
cross-attention to the prefix P_t, FFN, each behind an adaptive RMSNorm conditioned
on c = time_embed(tau) + W_z z (+ the ModeFlag embedding). The cross-attention keys
and values depend on the prefix only, so `prefix_kv` computes them once per chunk and
every Euler step reuses them; the norms' scales and shifts depend on tau and z only, so
`modulations` computes them for all Euler steps of a chunk in one batch."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from endolift.policy.config import ActionExpertConfig


class AdaRMSNorm(nn.Module):
    """RMSNorm whose scale and shift come from the condition c: x_hat * (1 + g(c)) + b(c)."""

    def __init__(self, width: int, cond: int):
        super().__init__()
        self.mod = nn.Linear(cond, 2 * width)
        nn.init.zeros_(self.mod.weight)
        nn.init.zeros_(self.mod.bias)

    def modulation(self, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(1 + g(c), b(c)), each [B, 1, W]."""
        g, b = self.mod(c).unsqueeze(1).chunk(2, dim=-1)
        return 1 + g, b

    def modulate(self, x: torch.Tensor, gb: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        return torch.addcmul(gb[1], F.rms_norm(x, (x.shape[-1],)), gb[0])

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return self.modulate(x, self.modulation(c))


class TanhGELU(nn.Module):
    """GELU, tanh approximation, as x * sigmoid(2u) with u = sqrt(2/pi) (x + 0.044715 x^3):
    0.5 (1 + tanh(u)) = sigmoid(2u) exactly, and PyTorch's CPU sigmoid is vectorised where
    its tanh is not (half the time; equal to F.gelu(approximate="tanh") to float rounding)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = 2.0 * math.sqrt(2.0 / math.pi)
        return x * torch.sigmoid(c * x + (0.044715 * c) * (x * x * x))


def time_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of flow time tau [B] -> [B, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=tau.device) / half)
    ang = tau[:, None] * 1000.0 * freqs[None]
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


def _rows(tree, rows: slice):
    """The same rows of every tensor in nested tuples."""
    return tuple(_rows(t, rows) for t in tree) if isinstance(tree, tuple) else tree[rows]


class Block(nn.Module):
    def __init__(self, cfg: ActionExpertConfig):
        super().__init__()
        w, h = cfg.width, cfg.heads
        self.heads = h
        self.n1, self.n2, self.n3 = AdaRMSNorm(w, w), AdaRMSNorm(w, w), AdaRMSNorm(w, w)
        self.qkv = nn.Linear(w, 3 * w, bias=False)
        self.self_out = nn.Linear(w, w, bias=False)
        self.cross_q = nn.Linear(w, w, bias=False)
        self.cross_kv = nn.Linear(w, 2 * w, bias=False)
        self.cross_out = nn.Linear(w, w, bias=False)
        self.ffn = nn.Sequential(nn.Linear(w, cfg.ffn_mult * w), TanhGELU(), nn.Linear(cfg.ffn_mult * w, w))

    def _split(self, x: torch.Tensor) -> torch.Tensor:        # [B, T, W] -> [B, h, T, W/h]
        b, t, w = x.shape
        return x.view(b, t, self.heads, w // self.heads).transpose(1, 2)

    def _merge(self, x: torch.Tensor) -> torch.Tensor:
        b, h, t, d = x.shape
        return x.transpose(1, 2).reshape(b, t, h * d)

    def prefix_kv(self, prefix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        k, v = self.cross_kv(prefix).chunk(2, dim=-1)
        return self._split(k), self._split(v)

    def modulations(self, c: torch.Tensor) -> tuple:
        return self.n1.modulation(c), self.n2.modulation(c), self.n3.modulation(c)

    def forward(self, x, mods, kv, prefix_mask):
        """`mods`: this block's `modulations(c)`."""
        q, k, v = self.qkv(self.n1.modulate(x, mods[0])).chunk(3, dim=-1)
        x = x + self.self_out(self._merge(F.scaled_dot_product_attention(self._split(q), self._split(k),
                                                                         self._split(v))))
        q = self._split(self.cross_q(self.n2.modulate(x, mods[1])))
        x = x + self.cross_out(self._merge(F.scaled_dot_product_attention(q, kv[0], kv[1], attn_mask=prefix_mask)))
        return x + self.ffn(self.n3.modulate(x, mods[2]))


class ActionExpert(nn.Module):
    """v_theta(P_t, s_t, x_tau, tau, z) -> [B, H, 3]."""

    def __init__(self, cfg: ActionExpertConfig, prefix_width: int, modeflag: bool = False, state_dim: int = 3):
        super().__init__()
        w = cfg.width
        self.cfg = cfg
        self.prefix_in = nn.Linear(prefix_width, w)
        self.state_in = nn.Linear(state_dim, w)
        self.action_in = nn.Linear(cfg.action_dim, w)
        self.positions = nn.Parameter(torch.randn(cfg.horizon + 1, w) * 0.02)     # state token + H chunk steps
        self.time_mlp = nn.Sequential(nn.Linear(cfg.time_embed_dim, w), nn.SiLU(), nn.Linear(w, w))
        self.latent_in = nn.Linear(cfg.latent_dim, w) if cfg.latent_dim > 0 else None
        # ModeFlag: the bit b -> embedding + MLP -> one prefix token and an AdaRMSNorm condition
        self.mode = nn.Sequential(nn.Embedding(2, w), nn.Linear(w, w), nn.SiLU(), nn.Linear(w, 2 * w)) \
            if modeflag else None
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.depth))
        self.out_norm = AdaRMSNorm(w, w)
        self.out = nn.Linear(w, cfg.action_dim)

    # -- prefix side: once per chunk -------------------------------------------------------------------
    def encode_prefix(self, prefix: torch.Tensor, prefix_mask: torch.Tensor, mode_bit: torch.Tensor | None = None):
        """Project P_t [B, L, d_p] (plus the ModeFlag token) and cache every block's cross K/V.
        Returns (kv per block, attention mask [B, 1, 1, L'], pooled prefix [B, W], mode cond or None)."""
        p = self.prefix_in(prefix)
        keep = prefix_mask.bool()
        mode_cond = None
        if self.mode is not None:
            token, mode_cond = self.mode(mode_bit.long()).chunk(2, dim=-1)
            p = torch.cat([p, token[:, None]], dim=1)
            keep = torch.cat([keep, torch.ones_like(keep[:, :1])], dim=1)
        kv = [blk.prefix_kv(p) for blk in self.blocks]
        pooled = (p * keep[..., None]).sum(1) / keep.sum(1, keepdim=True)
        return kv, keep[:, None, None, :], pooled, mode_cond

    # -- suffix side: every Euler step ----------------------------------------------------------------
    def condition(self, tau: torch.Tensor, z: torch.Tensor | None, mode_cond: torch.Tensor | None) -> torch.Tensor:
        c = self.time_mlp(time_embedding(tau, self.cfg.time_embed_dim))
        if self.latent_in is not None:
            c = c + self.latent_in(z)          # the VTL code is added to the time conditioning
        if mode_cond is not None:
            c = c + mode_cond
        return c

    def embed_suffix(self, state: torch.Tensor, x_tau: torch.Tensor) -> torch.Tensor:
        """[B, S] state (previous action, + proprioception) and [B, H, 3] noisy chunk ->
        [B, 1 + H, W] tokens."""
        tokens = torch.cat([self.state_in(state)[:, None], self.action_in(x_tau)], dim=1)
        return tokens + self.positions

    def modulations(self, tau: torch.Tensor, z: torch.Tensor | None, mode_cond: torch.Tensor | None) -> tuple:
        """Every norm's (1 + g, b) for condition c(tau, z, mode): per block, then the output norm."""
        c = self.condition(tau, z, mode_cond)
        return tuple(blk.modulations(c) for blk in self.blocks), self.out_norm.modulation(c)

    def euler_modulations(self, encoded, z: torch.Tensor | None, steps: int) -> list:
        """`modulations` for each Euler step k (tau = 1 - k / steps) of a batch, computed as
        one batch of steps * B conditions."""
        mode_cond = encoded[3]
        b = encoded[2].shape[0]
        tau = torch.tensor([1.0 - k * (1.0 / steps) for k in range(steps)]).repeat_interleave(b)
        rep = (lambda t: None if t is None else t.repeat(steps, 1))
        mods = self.modulations(tau, rep(z), rep(mode_cond))
        return [_rows(mods, slice(k * b, (k + 1) * b)) for k in range(steps)]

    def velocity(self, encoded, state, x_tau, tau, z, mods=None) -> torch.Tensor:
        """`mods` (from `modulations`) stands in for tau and z when given."""
        kv, mask, _, mode_cond = encoded
        blocks_mods, out_mods = mods if mods is not None else self.modulations(tau, z, mode_cond)
        x = self.embed_suffix(state, x_tau)
        for blk, blk_kv, blk_mods in zip(self.blocks, kv, blocks_mods):
            x = blk(x, blk_mods, blk_kv, mask)
        return self.out(self.out_norm.modulate(x[:, 1:], out_mods))


class Posterior(nn.Module):
    """q_phi(z | P_t, s_t, A) = N(mu, diag sigma^2): pools the prefix, the previous action
    and the target chunk."""

    def __init__(self, cfg: ActionExpertConfig, state_dim: int = 3):
        super().__init__()
        w = cfg.width
        self.chunk = nn.Sequential(nn.Linear(cfg.horizon * cfg.action_dim, w), nn.SiLU(), nn.Linear(w, w))
        self.state = nn.Linear(state_dim, w)
        self.head = nn.Sequential(nn.SiLU(), nn.Linear(3 * w, w), nn.SiLU(), nn.Linear(w, 2 * cfg.latent_dim))

    def forward(self, pooled_prefix, state, chunk) -> tuple[torch.Tensor, torch.Tensor]:
        h = torch.cat([pooled_prefix, self.state(state), self.chunk(chunk.flatten(1))], dim=-1)
        mu, logvar = self.head(h).chunk(2, dim=-1)
        return mu, logvar.clamp(-10.0, 10.0)
