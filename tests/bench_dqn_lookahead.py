"""Experiment: one-step lookahead with the visible next box over the shipped RS-125 DQN.

For the K best candidates by Q, score = shaped reward + 0.99 * max Q of the next box's
candidates (com rule, extreme points) on the believed heightmap after the placement; the
episode runs in the structured env (stack, yaw, corners). Prints greedy vs lookahead on the
same N unseen sequences (seeds 1,000,000+), paired. A measurement, not a test.

    source env.sh && python3 tests/bench_dqn_lookahead.py K N
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch

from bpp_agent.dqn.policy import DQNPolicy, score_candidates
from bpp_agent.runner import pack_sequence
from bpp_sim.packing import datasets
from bpp_sim.packing.candidates import heightmap_candidates, heightmaps_after
from bpp_sim.packing.env import PackingConfig
from bpp_sim.packing.reward import reward_terms, shaped_reward

GAMMA = 0.99
HEIGHT = 10


def next_box_value(policy: DQNPolicy, after: np.ndarray, box: np.ndarray) -> float:
    """max Q of the next box on a believed heightmap (-1 where it fits nowhere)."""
    cands, mask = heightmap_candidates(after[None], tuple(int(v) for v in box), HEIGHT,
                                       orientations='yaw', rule='com', generator='extreme')
    if not mask.any():
        return -1.0
    obs = {'heightmaps': after[None].astype(np.float32), 'box': box.astype(np.float32),
           'next_boxes': np.zeros((1, 3), np.float32)}
    q = score_candidates(policy.q_net, obs, {'action_mask': mask, 'candidates': cands})
    return float(np.max(q[mask]))


class LookaheadPolicy:
    """The shipped DQN, greedy (k = 0) or with the one-step lookahead over its k best."""

    def __init__(self, dqn: DQNPolicy, k: int) -> None:
        self.dqn, self.k = dqn, k
        self.name = f'dqn-lookahead-{k}' if k else 'dqn'

    def reset(self, seed: int | None = None) -> None:
        pass

    def select(self, obs: dict, info: dict) -> tuple[int, float]:
        cands, mask = info['candidates'], info['action_mask']
        q = score_candidates(self.dqn.q_net, obs, info)
        valid = np.flatnonzero(mask)
        box = obs['next_boxes'][0] if len(obs['next_boxes']) else np.zeros(3)
        if not self.k or not box.any() or len(valid) == 1:
            best = int(valid[np.argmax(q[valid])])
            return best, float(q[best])
        top = valid[np.argsort(-q[valid])[:self.k]]
        hm = obs['heightmaps'][0]
        afters = heightmaps_after(hm, cands)[top]
        scores = []
        for after, a in zip(afters, top):
            c = cands.at(int(a))
            dx, dy, dz = c['size']
            r = shaped_reward(reward_terms(hm, after, c['x'], c['y'], c['z'], dx, dy, dz,
                                           HEIGHT))
            scores.append(r + GAMMA * next_box_value(self.dqn, after, box))
        j = int(np.argmax(scores))
        return int(top[j]), float(scores[j])


def utilization(policy: LookaheadPolicy, seed: int) -> float:
    config = PackingConfig(stability='stack', orientations='yaw', candidates='corners',
                           lookahead=1)
    record = pack_sequence(datasets.generate('rs125', seed=seed), policy, 'structured', config)
    return float(record['utilization'])


def main() -> None:
    k, n = int(sys.argv[1]), int(sys.argv[2])
    torch.set_num_threads(1)
    policy = DQNPolicy()
    seeds = range(1_000_000, 1_000_000 + n)
    start = time.time()
    greedy = np.array([utilization(LookaheadPolicy(policy, 0), s) for s in seeds])
    ahead = np.array([utilization(LookaheadPolicy(policy, k), s) for s in seeds])
    diff = ahead - greedy
    print(f'K={k} N={n}: greedy {greedy.mean() * 100:.1f} %, lookahead '
          f'{ahead.mean() * 100:.1f} %, paired difference {diff.mean() * 100:+.2f} points '
          f'(SE {diff.std(ddof=1) / np.sqrt(n) * 100:.2f}), {time.time() - start:.0f} s')


if __name__ == '__main__':
    main()
