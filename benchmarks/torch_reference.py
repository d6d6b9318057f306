"""The paper's learning update written the way its authors wrote it: PyTorch,
eager, one network at a time.

This is a benchmark baseline only (``benchmarks/learn_throughput.py``), not
part of the ``hfojax`` package, and ``torch`` is an optional dependency
(``pip install torch==2.13.0``, the ``bench`` extra).

One FULL UPDATE (``FullUpdate.step``) is what the reference code does for each
of its ``int(episode_steps / 10)`` updates at the end of an episode:

1. exploiter DDPG update on the extrinsic reward and its Monte Carlo return,
2. explorer DDPG update (a second, independent DDPG) on the intrinsic reward
   and its return,
3. predictor update: MSE of P(s, a) against concat(s', r).

Each DDPG update (Hausknecht & Stone 2016, and the authors' port of it):

- critic: mixed MC/TD target
  ``y = beta * R_mc + (1 - beta) * (r + gamma * (1 - terminal) * Q'(s', mu'(s')))``
  from the target networks, loss ``mse(Q(s, a), y)``, backward, clip the
  gradient norm at 10, Adam step;
- actor (with the freshly updated critic): ``a = mu(s)``, ``dQ.mean()/da``
  through the critic, inverted against the bounds (inverting gradients), then
  ``a.backward(-inverted_grad)`` into the actor, clip 10, Adam step;
- soft target update ``target <- tau * online + (1 - tau) * target``.

Networks: ``nn.Sequential`` of Linear + LeakyReLU(0.01), linear output,
weights N(0, 0.01), zero biases (the paper's init; same as
``hfojax.learner.networks``).

The math matches ``hfojax.learner.ddpg.update`` / ``hfojax.learner.curiosity.predictor_update``
(``learn_throughput.py --check`` compares one full update from identical
parameters), except that the authors' predictor loss is torch's ``mse_loss``
(mean over the 60 outputs) while ``hfojax`` sums over them (the paper's
squared norm); ``predictor_loss="sum"`` selects the latter.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, init_std: float = 0.01) -> nn.Sequential:
    """Linear + LeakyReLU(0.01) layers and a linear output; N(0, init_std), zero bias."""
    layers: list[nn.Module] = []
    d = in_dim
    for width in hidden:
        layers += [nn.Linear(d, width), nn.LeakyReLU(0.01)]
        d = width
    layers.append(nn.Linear(d, out_dim))
    net = nn.Sequential(*layers)
    if init_std > 0:
        for m in net.modules():
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, 0.0, init_std)
                nn.init.zeros_(m.bias)
    return net


class Critic(nn.Module):
    """Q(s, a) = MLP(concat(s, a)) -> [B]."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int], init_std: float = 0.01):
        super().__init__()
        self.net = mlp(state_dim + action_dim, hidden, 1, init_std)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([s, a], dim=1)).squeeze(1)


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """Defaults: the paper / ``hfojax.learner.ddpg.DDPGHyper``."""

    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    betas: tuple[float, float] = (0.95, 0.999)
    clip_norm: float = 10.0
    tau: float = 1e-3
    gamma: float = 0.99
    beta: float = 0.2


class DDPG:
    """One parametrised-action DDPG agent (online + target actor and critic)."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int],
                 lo: torch.Tensor, hi: torch.Tensor, cfg: DDPGConfig = DDPGConfig()):
        self.cfg = cfg
        self.actor = mlp(state_dim, hidden, action_dim)
        self.critic = Critic(state_dim, action_dim, hidden)
        self.target_actor = mlp(state_dim, hidden, action_dim)
        self.target_critic = Critic(state_dim, action_dim, hidden)
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critic.load_state_dict(self.critic.state_dict())
        for p in list(self.target_actor.parameters()) + list(self.target_critic.parameters()):
            p.requires_grad_(False)
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor, betas=cfg.betas)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic, betas=cfg.betas)
        self.lo, self.hi = lo, hi
        self.width = hi - lo

    def invert_gradients(self, grad: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """g * (hi - p) / width where g > 0 (Q grows with p), else g * (p - lo) / width."""
        return torch.where(grad > 0, grad * (self.hi - a) / self.width,
                           grad * (a - self.lo) / self.width)

    def update(self, s, a, s2, terminal, r, mc) -> tuple[float, float]:
        cfg = self.cfg
        # Critic: mixed MC/TD target from the target networks.
        with torch.no_grad():
            next_q = self.target_critic(s2, self.target_actor(s2))
            y = cfg.beta * mc + (1.0 - cfg.beta) * (r + cfg.gamma * (1.0 - terminal) * next_q)
        q = self.critic(s, a)
        critic_loss = F.mse_loss(q, y)
        self.critic_optim.zero_grad()
        critic_loss.backward()
        nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.clip_norm)
        self.critic_optim.step()

        # Actor: dQ.mean()/da at a = mu(s) with the updated critic, inverted,
        # then a.backward(-inverted) (Hausknecht's and the authors' code).
        action = self.actor(s)
        action_in = action.detach().requires_grad_(True)
        q_pi = self.critic(s, action_in)
        self.critic.zero_grad()
        q_pi.mean().backward()  # as in the authors' code: also fills critic grads, discarded
        inverted = self.invert_gradients(action_in.grad, action.detach())
        self.actor_optim.zero_grad()
        action.backward(-inverted)
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.cfg.clip_norm)
        self.actor_optim.step()

        # Soft target update.
        with torch.no_grad():
            for tgt, src in ((self.target_actor, self.actor), (self.target_critic, self.critic)):
                for pt, ps in zip(tgt.parameters(), src.parameters()):
                    pt.mul_(1.0 - cfg.tau).add_(ps, alpha=cfg.tau)
        return critic_loss.item(), -q_pi.mean().item()


class Predictor:
    """CE forward model P(s, a) -> (s', r), Adam (torch defaults) + clip 10."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int],
                 lr: float = 1e-3, clip_norm: float = 10.0, loss: str = "mean"):
        if loss not in ("mean", "sum"):
            raise ValueError(f"loss {loss!r} must be 'mean' (authors: mse_loss) or 'sum' (paper)")
        self.net = mlp(state_dim + action_dim, hidden, state_dim + 1)
        self.optim = torch.optim.Adam(self.net.parameters(), lr=lr)
        self.clip_norm = clip_norm
        self.loss = loss

    def update(self, s, a, s2, r) -> float:
        pred = self.net(torch.cat([s, a], dim=1))
        target = torch.cat([s2, r.unsqueeze(1)], dim=1)
        if self.loss == "mean":
            loss = F.mse_loss(pred, target)
        else:
            loss = (pred - target).pow(2).sum(1).mean()
        self.optim.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.net.parameters(), self.clip_norm)
        self.optim.step()
        return loss.item()


class FullUpdate:
    """Exploiter + explorer + predictor, updated one after another."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int],
                 lo, hi, cfg: DDPGConfig = DDPGConfig(), predictor_loss: str = "mean",
                 seed: int = 0):
        torch.manual_seed(seed)
        lo = torch.as_tensor(lo, dtype=torch.float32)
        hi = torch.as_tensor(hi, dtype=torch.float32)
        self.exploiter = DDPG(state_dim, action_dim, hidden, lo, hi, cfg)
        self.explorer = DDPG(state_dim, action_dim, hidden, lo, hi, cfg)
        self.predictor = Predictor(state_dim, action_dim, hidden, loss=predictor_loss)

    def step(self, b: dict[str, torch.Tensor]) -> tuple[float, float, float]:
        """One full update on batch ``b`` (keys as ``learn_throughput.make_batches``).

        Returns (exploiter critic loss, explorer critic loss, predictor loss);
        the ``.item()`` calls are the authors' own logging syncs.
        """
        l1, _ = self.exploiter.update(b["obs"], b["action"], b["next_obs"], b["terminal"],
                                      b["reward"], b["mc_return"])
        l2, _ = self.explorer.update(b["obs"], b["action"], b["next_obs"], b["terminal"],
                                     b["intrinsic_reward"], b["intrinsic_return"])
        l3 = self.predictor.update(b["obs"], b["action"], b["next_obs"], b["reward"])
        return l1, l2, l3
