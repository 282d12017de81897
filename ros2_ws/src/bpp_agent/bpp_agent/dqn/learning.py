"""The pieces of Algorithm 1 that are pure arithmetic: epsilon schedule, n-step returns,
TD targets and the loss step. No environment here, so each is unit-tested on its own."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def linear_epsilon(step: int, start: float, end: float, decay_steps: int) -> float:
    """Epsilon decays linearly from start to end over decay_steps, then stays at end."""
    frac = min(max(step, 0) / max(decay_steps, 1), 1.0)
    return start + frac * (end - start)


def n_step_returns(rewards: np.ndarray, gamma: float,
                   n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each step t of a finished episode of T steps: the n-step return
    sum_{i<n} gamma^i r_{t+i}, the bootstrap discount (gamma^n, or 0 when the episode ends
    first) and the index of the step whose *next* state is bootstrapped from (t + n - 1)."""
    rewards = np.asarray(rewards, dtype=np.float64)
    steps = len(rewards)
    returns = np.zeros(steps)
    discounts = np.zeros(steps)
    last = np.minimum(np.arange(steps) + n - 1, steps - 1)
    for t in range(steps):
        window = rewards[t:t + n]
        returns[t] = np.sum(window * gamma ** np.arange(len(window)))
        discounts[t] = gamma ** n if t + n < steps else 0.0
    return returns.astype(np.float32), discounts.astype(np.float32), last


def td_targets(reward: torch.Tensor, discount: torch.Tensor, next_q_online: torch.Tensor,
               next_q_target: torch.Tensor, double_dqn: bool) -> torch.Tensor:
    """y = r + discount * max_a' Q(s', a'; theta-) (discount 0 at terminal s').

    With double_dqn the online network picks a' and the target network values it. Rows of s'
    without a valid candidate (-inf everywhere) bootstrap 0.
    """
    if double_dqn:
        best = next_q_online.argmax(dim=1, keepdim=True)
        next_value = next_q_target.gather(1, best).squeeze(1)
    else:
        next_value = next_q_target.max(dim=1).values
    next_value = torch.where(torch.isfinite(next_value), next_value,
                             torch.zeros_like(next_value))
    return reward + discount * next_value


def gradient_step(q_net: nn.Module, target_net: nn.Module, optimizer: torch.optim.Optimizer,
                  batch: dict[str, torch.Tensor], double_dqn: bool, huber_delta: float,
                  max_grad_norm: float) -> tuple[float, float]:
    """One Huber-loss step of Algorithm 1 line 18 on a replay minibatch -> (loss, mean Q)."""
    one = torch.ones(batch['rect'].shape[0], 1, dtype=torch.bool)
    q = q_net(batch['heightmap'], batch['rect'].unsqueeze(1), one,
              batch['next_boxes']).squeeze(1)
    with torch.no_grad():
        args = (batch['next_heightmap'], batch['next_rects'], batch['next_mask'],
                batch['next_next_boxes'])
        next_q_target = target_net(*args)
        next_q_online = q_net(*args) if double_dqn else next_q_target
        target = td_targets(batch['reward'], batch['discount'], next_q_online,
                            next_q_target, double_dqn)
    loss = nn.functional.huber_loss(q, target, delta=huber_delta)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(q_net.parameters(), max_grad_norm)
    optimizer.step()
    return float(loss.detach()), float(q.detach().mean())


def update_target(q_net: nn.Module, target_net: nn.Module, tau: float) -> None:
    """Hard copy (tau = 1) or Polyak averaging of the online weights into the target."""
    with torch.no_grad():
        for p_target, p in zip(target_net.parameters(), q_net.parameters()):
            p_target.mul_(1.0 - tau).add_(p, alpha=tau)
