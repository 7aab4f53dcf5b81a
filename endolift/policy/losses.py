"""The paper's training objective, term by term (eq. "loss"):

    x_tau = (1 - tau) A + tau eps,  u = eps - A,  tau ~ U(0, 1)
    L_flow = E || v_theta(P, s, x_tau, tau, z) - u ||^2
    K_ij = -1/2 (1 + log sigma_ij^2 - mu_ij^2 - sigma_ij^2)
    L_KL^FB = 1/B sum_i sum_j max(K_ij, 0.5)
    L = L_flow + beta(s) L_KL^FB,  beta(s) = 1e-3 min(1, s / 500)"""

from __future__ import annotations

import torch


def flow_path(actions: torch.Tensor, eps: torch.Tensor, tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """[B, H, 3] target, noise and [B] time -> (x_tau, u)."""
    t = tau[:, None, None]
    return (1 - t) * actions + t * eps, eps - actions


def flow_loss(v: torch.Tensor, u: torch.Tensor, mask: torch.Tensor, valid_steps: float | None = None) -> torch.Tensor:
    """Squared error summed over the 3 channels, averaged over the valid chunk steps
    ([B, H] horizon mask): padded steps past an episode end or an instruction switch
    carry no target. `valid_steps`: the count to divide by, when this batch is a part of
    a larger one (its share of that batch's mean)."""
    per_step = ((v - u) ** 2).sum(-1)
    m = mask.float()
    return (per_step * m).sum() / (m.sum().clamp_min(1.0) if valid_steps is None else max(valid_steps, 1.0))


def kl_per_dim(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """K_ij of N(mu, sigma^2) against N(0, 1), per batch element and latent dimension."""
    return -0.5 * (1 + logvar - mu ** 2 - logvar.exp())


def free_bits_kl(mu: torch.Tensor, logvar: torch.Tensor, floor_nats: float, batch: int | None = None) -> torch.Tensor:
    """The floor applies per dimension before the sum over dimensions, then the batch mean
    (`batch`: the size of the larger batch this one is a part of: its share of that mean)."""
    per_sample = kl_per_dim(mu, logvar).clamp_min(floor_nats).sum(-1)
    return per_sample.mean() if batch is None else per_sample.sum() / batch


def beta(step: int, beta_max: float, ramp_steps: int) -> float:
    return beta_max * min(1.0, step / ramp_steps)
