"""The latent-conditioned rectified-flow (LCRF) action expert, read top to bottom in
the order the data flows (openpi's pi0.py layout):

    helpers (AdaRMSNorm, attention, blocks) -> suffix tokens -> velocity -> posterior

Tokens: one previous-action state token s_t and H noisy action tokens x_tau, plus
learned chunk positions. Each block: self-attention over state/action tokens,
cross-attention to the prefix P_t, FFN, each behind an adaptive RMSNorm conditioned
on c = time_embed(tau) + W_z z (+ the ModeFlag embedding). The cross-attention keys
and values depend on the prefix only, so `prefix_kv` computes them once per chunk and
every Euler step reuses them; the norms' scales and shifts depend on tau and z only, and
the state token on the state only, so `euler_velocity` computes them for all Euler steps
of a chunk at once (on a CPU, a small expert's time goes mostly to per-call overhead)."""

from __future__ import annotations

import math
from typing import NamedTuple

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

    def step_modulations(self, c: torch.Tensor, steps: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """`modulation` of c [steps * B, cond] (step-major), one pair per step."""
        g, b = self.mod(c).view(steps, c.shape[0] // steps, 1, -1).chunk(2, dim=-1)
        return list(zip((1 + g).unbind(0), b.unbind(0)))


def modulate(x: torch.Tensor, gb: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """RMS-normalise x [B, T, W], then scale and shift it by an `AdaRMSNorm.modulation`."""
    return torch.addcmul(gb[1], F.rms_norm(x, (x.shape[-1],)), gb[0])


_GELU_C = 2.0 * math.sqrt(2.0 / math.pi)


def tanh_gelu(x: torch.Tensor) -> torch.Tensor:
    """GELU, tanh approximation, as x * sigmoid(2u) with u = sqrt(2/pi) (x + 0.044715 x^3):
    0.5 (1 + tanh(u)) = sigmoid(2u) exactly, and PyTorch's CPU sigmoid is vectorised where
    its tanh is not (half the time; equal to F.gelu(approximate="tanh") to float rounding)."""
    return x * torch.sigmoid(_GELU_C * x + (0.044715 * _GELU_C) * (x * x * x))


class TanhGELU(nn.Module):
    """`tanh_gelu` as a module: the FFN's place between its two projections."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return tanh_gelu(x)


def time_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of flow time tau [B] -> [B, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=tau.device) / half)
    ang = tau[:, None] * 1000.0 * freqs[None]
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class BlockWeights(NamedTuple):
    """A block's tensors, read out of its modules once: at a few microseconds per module
    call, the calls cost a small expert a fifth of its chunk on a CPU."""
    heads: int
    qkv: torch.Tensor
    self_out: torch.Tensor
    cross_q: torch.Tensor
    cross_out: torch.Tensor
    ffn_in: torch.Tensor
    ffn_in_bias: torch.Tensor
    ffn_out: torch.Tensor
    ffn_out_bias: torch.Tensor


def _merge(x: torch.Tensor) -> torch.Tensor:                  # [B, h, T, W/h] -> [B, T, W]
    b, h, t, d = x.shape
    return x.transpose(1, 2).reshape(b, t, h * d)


def block(x: torch.Tensor, w: BlockWeights, mods, kv, prefix_mask) -> torch.Tensor:
    """One block on tokens x [B, T, W]: self-attention, cross-attention to the prefix's
    cached K/V, FFN, each behind its norm's modulation (`mods`: `Block.modulations`)."""
    b, t, width = x.shape
    h = w.heads
    q, k, v = F.linear(modulate(x, mods[0]), w.qkv).view(b, t, 3, h, width // h).permute(2, 0, 3, 1, 4).unbind(0)
    x = x + F.linear(_merge(F.scaled_dot_product_attention(q, k, v)), w.self_out)
    q = F.linear(modulate(x, mods[1]), w.cross_q).view(b, t, h, width // h).transpose(1, 2)
    x = x + F.linear(_merge(F.scaled_dot_product_attention(q, kv[0], kv[1], attn_mask=prefix_mask)), w.cross_out)
    return x + F.linear(tanh_gelu(F.linear(modulate(x, mods[2]), w.ffn_in, w.ffn_in_bias)), w.ffn_out, w.ffn_out_bias)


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

    def prefix_kv(self, prefix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        k, v = self.cross_kv(prefix).chunk(2, dim=-1)
        return self._split(k), self._split(v)

    def modulations(self, c: torch.Tensor) -> tuple:
        return self.n1.modulation(c), self.n2.modulation(c), self.n3.modulation(c)

    def step_modulations(self, c: torch.Tensor, steps: int) -> list[tuple]:
        return list(zip(*(n.step_modulations(c, steps) for n in (self.n1, self.n2, self.n3))))

    def weights(self) -> BlockWeights:
        ffn_in, ffn_out = self.ffn[0], self.ffn[2]
        return BlockWeights(self.heads, self.qkv.weight, self.self_out.weight, self.cross_q.weight,
                            self.cross_out.weight, ffn_in.weight, ffn_in.bias, ffn_out.weight, ffn_out.bias)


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

    def state_token(self, state: torch.Tensor) -> torch.Tensor:
        """[B, S] state (previous action, + proprioception, + route cue) -> [B, 1, W]."""
        return self.state_in(state)[:, None] + self.positions[:1]

    def _weights(self) -> tuple:
        """What `_velocity` reads, out of the modules once (see `BlockWeights`)."""
        return (self.action_in.weight, self.action_in.bias, self.positions[1:], [blk.weights() for blk in self.blocks],
                self.out.weight, self.out.bias)

    @staticmethod
    def _velocity(weights, encoded, state_token, x_tau, mods) -> torch.Tensor:
        """[B, H, 3] noisy chunk -> its velocity, the tokens being the state token then
        the H action tokens; `mods` = (per block `Block.modulations`, the output norm's)."""
        action_w, action_b, positions, blocks, out_w, out_b = weights
        kv, mask = encoded[:2]
        x = torch.cat([state_token, F.linear(x_tau, action_w, action_b) + positions], dim=1)
        for blk_w, blk_kv, blk_mods in zip(blocks, kv, mods[0]):
            x = block(x, blk_w, blk_mods, blk_kv, mask)
        return F.linear(modulate(x[:, 1:], mods[1]), out_w, out_b)

    def velocity(self, encoded, state, x_tau, tau, z) -> torch.Tensor:
        c = self.condition(tau, z, encoded[3])
        mods = tuple(blk.modulations(c) for blk in self.blocks), self.out_norm.modulation(c)
        return self._velocity(self._weights(), encoded, self.state_token(state), x_tau, mods)

    def euler_velocity(self, encoded, state, z: torch.Tensor | None, steps: int):
        """v(x, tau) for Euler steps k = 0 .. steps - 1 (tau = 1 - k / steps), called in
        that order: `velocity` with the conditions of all steps computed as one batch of
        steps * B and the state token once."""
        b = state.shape[0]
        tau = torch.tensor([1.0 - k * (1.0 / steps) for k in range(steps)]).repeat_interleave(b)
        rep = (lambda t: None if t is None else t.repeat(steps, 1))
        c = self.condition(tau, rep(z), rep(encoded[3]))
        per_block = [blk.step_modulations(c, steps) for blk in self.blocks]
        mods = iter(zip(zip(*per_block), self.out_norm.step_modulations(c, steps)))
        weights, token = self._weights(), self.state_token(state)
        return lambda x_tau, tau: self._velocity(weights, encoded, token, x_tau, next(mods))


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
