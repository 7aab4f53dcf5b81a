"""EndoLIFT: PaliGemma 2 prefix + latent-conditioned rectified-flow expert.

    embed_prefix   image + instruction -> P_t, then the expert's cached cross K/V
    compute_loss   flow matching on the noisy chunk + beta(s) * free-bits KL of the VTL
    sample_actions z ~ N(0, I), x_1 = eps, 20 Euler steps tau: 1 -> 0 (prefix reused)

Actions are normalized ([60, 150, 150]); shapes: images [B, 3, S, S] uint8, state
[B, 3] (the previous action; + 6 with proprioception, + 3 with the route cue), chunks [B, H=32, 3]. The network needs neither the twin nor pygame."""

from __future__ import annotations

import torch
from torch import nn

from endolift.policy import losses
from endolift.policy.config import PolicyConfig
from endolift.errors import PolicyError
from endolift.policy.action_expert import ActionExpert, Posterior
from endolift.policy.prefix import Backbone


class EndoLIFT(nn.Module):
    def __init__(self, cfg: PolicyConfig, backbone: Backbone | None = None):
        super().__init__()
        self.cfg = cfg
        self.backbone = backbone or Backbone.build(cfg.backbone)
        ec = cfg.expert
        self.expert = ActionExpert(ec, self.backbone.width, modeflag=cfg.variant == "modeflag",
                                   state_dim=cfg.state_dim)
        self.posterior = Posterior(ec, cfg.state_dim) if ec.latent_dim > 0 else None

    def add_route_input(self) -> None:
        """Widen the state inputs by the route cue's entries at zero weight, so a policy
        trained without it starts out computing exactly what it did."""
        from dataclasses import replace

        from twin.route import ROUTE_DIM

        def widened(layer: nn.Linear) -> nn.Linear:
            wider = nn.Linear(layer.in_features + ROUTE_DIM, layer.out_features)
            with torch.no_grad():
                wider.weight.zero_()
                wider.weight[:, :layer.in_features] = layer.weight
                wider.bias.copy_(layer.bias)
            return wider

        self.expert.state_in = widened(self.expert.state_in)
        if self.posterior is not None:
            self.posterior.state = widened(self.posterior.state)
        self.cfg = replace(self.cfg, route=True)

    # -- prefix ------------------------------------------------------------------------------------------
    def embed_prefix(self, images: torch.Tensor, instructions: list[str], mode_bits: torch.Tensor | None = None):
        if self.cfg.variant == "modeflag":
            if any(text.strip() for text in instructions):
                raise PolicyError("the modeflag variant takes no instruction text (a constant neutral prompt and a "
                                  "mode bit); got " + repr(next(t for t in instructions if t.strip())))
            if mode_bits is None:
                raise PolicyError("the modeflag variant needs mode_bits (0 advance, 1 retract)")
        elif mode_bits is not None:
            raise PolicyError(f"the {self.cfg.variant} variant takes its mode from the instruction, not a bit")
        ids, mask = self.backbone.tokenize(instructions)
        prefix = self.backbone(images, ids.to(images.device), mask.to(images.device))
        return self.expert.encode_prefix(prefix, mask.to(images.device), mode_bits)

    # -- training ------------------------------------------------------------------------------------------
    def compute_loss(self, batch: dict, step: int, generator: torch.Generator | None = None,
                     prior_fraction: float = 0.0, share: tuple[int, int, float] | None = None) -> dict:
        """batch: image, instruction, state, actions, action_mask (and mode_bit for modeflag).
        `prior_fraction` of the samples condition on z from the prior, as at inference,
        instead of the posterior's, which sees the target chunk: where the latent may carry
        the mode of the chunk (the posterior reads it off the actions), those samples can
        only get it from the instruction.

        `share` = (first row, global batch size, valid chunk steps in the global batch):
        this batch is rows [first, first + B) of a global batch split across processes
        (torchrun). Its noise is those rows of the global batch's draw, and its losses are
        its share of the global means: the processes' losses add up to the one process's."""
        actions, state, mask = batch["actions"], batch["state"], batch["action_mask"]
        encoded = self.embed_prefix(batch["image"], list(batch["instruction"]), batch.get("mode_bit"))
        b = actions.shape[0]
        first, n = (0, b) if share is None else share[:2]

        def draw(sample, *shape, dtype=actions.dtype):      # this batch's rows of the global draw, on the CPU
            return sample((n, *shape), generator=generator, dtype=dtype)[first:first + b].to(actions.device)

        eps = draw(torch.randn, *actions.shape[1:])
        tau = draw(torch.rand)
        x_tau, u = losses.flow_path(actions, eps, tau)
        z, kl = None, torch.zeros((), device=actions.device)
        if self.posterior is not None:
            mu, logvar = self.posterior(encoded[2], state, actions)
            z = mu + (0.5 * logvar).exp() * draw(torch.randn, mu.shape[1], dtype=mu.dtype)
            kl = losses.free_bits_kl(mu, logvar, self.cfg.flow.free_bits_nats, None if share is None else n)
            if prior_fraction > 0:
                prior = draw(torch.rand, dtype=torch.float32) < prior_fraction
                z = torch.where(prior[:, None], draw(torch.randn, mu.shape[1], dtype=mu.dtype), z)
        v = self.expert.velocity(encoded, state, x_tau, tau, z)
        flow = losses.flow_loss(v, u, mask, None if share is None else share[2])
        beta = losses.beta(step, self.cfg.flow.beta_max, self.cfg.flow.beta_ramp_steps)
        return {"loss": flow + beta * kl, "flow": flow.detach(), "kl": kl.detach(), "beta": beta}

    def forward(self, batch: dict, step: int, generator: torch.Generator | None = None,
                prior_fraction: float = 0.0, share: tuple[int, int, float] | None = None) -> dict:
        """The training loss (`compute_loss`): what DistributedDataParallel calls."""
        return self.compute_loss(batch, step, generator, prior_fraction, share)

    # -- inference ---------------------------------------------------------------------------------------
    @torch.inference_mode()         # a little less per-op bookkeeping than no_grad
    def sample_actions(self, images: torch.Tensor, instructions: list[str], state: torch.Tensor,
                       mode_bits: torch.Tensor | None = None, generator: torch.Generator | None = None,
                       noise: tuple[torch.Tensor, torch.Tensor | None] | None = None) -> torch.Tensor:
        """-> [B, H, 3] normalized chunk. The prefix and its cross K/V are computed once.
        `noise` = (x_1 [B, H, 3], z [B, latent] or None) fixes the draw per sample; else
        both come from `generator`."""
        ec = self.cfg.expert
        encoded = self.embed_prefix(images, instructions, mode_bits)
        if noise is None:
            b = state.shape[0]
            noise = (torch.randn((b, ec.horizon, ec.action_dim), generator=generator),       # x at tau = 1
                     torch.randn((b, ec.latent_dim), generator=generator) if ec.latent_dim > 0 else None)
        noise = tuple(None if x is None else x.to(state.device) for x in noise)     # drawn on the CPU
        return self.chunk_from(encoded, state, *noise)

    def chunk_from(self, encoded, state: torch.Tensor, x1: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
        """The chunk the Euler steps integrate from the draw (x_1, z), for an encoded prefix
        (`ActionExpert.encode_prefix`)."""
        steps = self.cfg.flow.euler_steps
        return integrate(self.expert.euler_velocity(encoded, state, z, steps), x1, steps)

    def frame_noise(self, seed: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One sample's (x_1 [H, 3], z [latent] or None) from its own seed."""
        ec = self.cfg.expert
        g = torch.Generator().manual_seed(int(seed))
        return (torch.randn((ec.horizon, ec.action_dim), generator=g),
                torch.randn((ec.latent_dim,), generator=g) if ec.latent_dim > 0 else None)

    def frames_noise(self, seeds) -> tuple[torch.Tensor, torch.Tensor | None]:
        """`frame_noise` of each seed, stacked: (x_1 [B, H, 3], z [B, latent] or None)."""
        noise = [self.frame_noise(s) for s in seeds]
        return torch.stack([n[0] for n in noise]), (torch.stack([n[1] for n in noise]) if noise[0][1] is not None
                                                   else None)


def integrate(velocity, x1: torch.Tensor, steps: int) -> torch.Tensor:
    """Euler from tau = 1 to 0: x <- x - (1 / steps) v(x, tau), since dx/dtau = u."""
    x, dt = x1, 1.0 / steps
    for k in range(steps):
        tau = torch.full((x.shape[0],), 1.0 - k * dt, dtype=x.dtype)
        x = x - dt * velocity(x, tau)
    return x
