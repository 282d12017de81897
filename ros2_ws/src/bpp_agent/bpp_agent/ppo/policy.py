"""`MapPolicy`: the trained position-map actor as a `bpp_agent.policy.Policy`.

Greedy: each offered candidate is scored by the actor's logit at its (orientation, x, y) cell,
so the policy runs over any candidate generator (with `grid`, the one it was trained on, that
is every feasible cell of the map).

The score may also charge for the paper's hole term (bpp_sim.packing.reward): score = logit -
hole_weight * v_hole, v_hole in cells, the empty volume the box would enclose under itself.
The actor was trained on the volume reward alone; this prior, a ranking change at decision time
only, gained about 1 point on held-out validation sequences of both shipped problems (docs/ppo.md),
so HOLE_WEIGHT is the default and hole_weight=0 is the bare actor. A candidate-set actor
(network.kind candidates) packs more without it on the same validation seeds, so its default
is 0.

Several containers (one joint candidate list): the actor runs once per container map that has
a feasible candidate. Logits of different maps are not comparable (a softmax ignores a
constant added to all of one state's logits), so each candidate is scored by its
log-probability under the actor among its own container's feasible candidates
(container_score='log-softmax', the default), then less the hole term as above; the best
across containers wins. container_score='logit' compares the raw logits instead; 'oldest' is
a hybrid, not a learnt container choice: the oldest container that takes the box (as
bin-first-fit, ids from info['container_ids']), the actor's best position in it. With one
container all three give the same choice and the score stays the logit."""

from __future__ import annotations

import numpy as np
import torch

from bpp_agent.ppo.candidate_observation import FEATURES, encode
from bpp_agent.ppo.checkpoint import default_checkpoint, load_policy
from bpp_agent.ppo.checkpoint import n_orientations as trained_orientations
from bpp_agent.ppo.observation import state_channels
from bpp_sim.packing.reward import hole_volumes

# Chosen on validation seeds 3,000,000-3,000,499 (never trained on, never evaluated on) among
# 0, 0.25, 0.5, 1: the best on CUT-2 and within 0.1 point of the best on RS-125.
HOLE_WEIGHT = 0.5
CONTAINER_SCORES = ('log-softmax', 'logit', 'oldest')


class MapPolicy:
    name = 'ppo'

    def __init__(self, checkpoint: str | None = None, device: str = 'cpu',
                 threads: int | None = 1, hole_weight: float | None = None,
                 container_score: str = 'log-softmax') -> None:
        # One intra-op thread, as DQNPolicy: per-step batches are tiny.
        if threads is not None:
            torch.set_num_threads(threads)
        if hole_weight is not None and not hole_weight >= 0:
            raise ValueError(f'hole_weight must be >= 0 (logit per cell of hole), got '
                             f'{hole_weight}')
        if container_score not in CONTAINER_SCORES:
            raise ValueError(f'container_score must be one of {CONTAINER_SCORES}, got '
                             f'{container_score!r}')
        self.container_score = container_score
        if checkpoint is None:
            checkpoint = str(default_checkpoint())
        self.checkpoint = str(checkpoint)
        self.net, self.config, self.meta = load_policy(checkpoint, device)
        e = self.config.env
        self.size = (int(e.grid[0]), int(e.grid[1]), int(e.height))
        # network.kind candidates: a candidate-set actor, which reads any grid.
        self.candidate_set = self.config.network.kind == 'candidates'
        if hole_weight is None:  # the checkpoint kind's default (module docstring)
            hole_weight = 0.0 if self.candidate_set else HOLE_WEIGHT
        self.hole_weight = float(hole_weight)

    def reset(self, seed: int | None = None) -> None:
        """Greedy and stateless: nothing to reset (the seed is accepted for the protocol)."""

    def require_grid(self, grid: tuple[int, ...]) -> None:
        """ValueError unless this checkpoint reads a container of grid (L, W) cells (a
        candidate-set actor reads any)."""
        if not self.candidate_set and tuple(int(g) for g in grid[:2]) != self.size[:2]:
            raise ValueError(f'PPO checkpoint {self.checkpoint} reads a {self.size[0]}x'
                             f'{self.size[1]} heightmap, this container is {grid[0]}x{grid[1]}'
                             ' cells')

    def scores(self, obs: dict, info: dict) -> np.ndarray:
        """The score of every candidate (see the module docstring), less hole_weight * its
        hole volume (cells) in its container; -inf where the mask is False."""
        heightmaps = np.asarray(obs['heightmaps'])
        self.require_grid(heightmaps.shape[1:])
        cands = info['candidates']
        mask = np.asarray(info['action_mask'], bool)[:len(cands.x)]
        orientation = np.asarray(cands.orientation)
        n_orientations = trained_orientations(self.config)
        if (orientation[mask] >= n_orientations).any():
            raise ValueError(f'PPO checkpoint {self.checkpoint} knows {n_orientations} '
                             'orientation(s) (its env.orientations '
                             f'{self.config.env.orientations!r}); the env offers more')
        slot = np.asarray(cands.container, np.int64)
        if (slot[mask] >= len(heightmaps)).any():
            raise ValueError('a candidate names a container the observation does not have')
        if self.container_score == 'oldest' and mask.any():
            ids = np.asarray(info.get('container_ids', np.arange(len(heightmaps))))
            age = ids[np.clip(slot, 0, len(ids) - 1)]
            mask = mask & (age == age[mask].min())
        slots = np.unique(slot[mask])  # only the maps with something feasible run the net
        if self.candidate_set:
            return self._candidate_scores(heightmaps, obs, cands, mask, slot, slots)
        state = np.stack([state_channels(heightmaps[c], obs['box'], obs['next_boxes'],
                                         self.size, self.net.settings.next_boxes)
                          for c in slots]) if len(slots) else None
        out = np.full(len(cands.x), -np.inf, np.float32)
        if state is None:
            return out
        all_cells = torch.ones(len(slots), n_orientations * self.size[0] * self.size[1],
                               dtype=bool)
        with torch.no_grad():
            logits, _ = self.net(torch.from_numpy(state), all_cells)
        logits = logits.numpy()
        length, width = self.size[:2]
        cell = (np.minimum(orientation, n_orientations - 1) * length
                + np.asarray(cands.x)) * width + np.asarray(cands.y)
        row = np.searchsorted(slots, slot)
        i = np.flatnonzero(mask)
        out[i] = logits[row[i], cell[i]]
        if len(slots) > 1 and self.container_score == 'log-softmax':
            for r in range(len(slots)):
                # Each feasible cell once: a candidate list may repeat a placement.
                own = i[row[i] == r]
                cells = np.unique(cell[own])
                top = logits[r, cells].max()
                norm = top + np.log(np.exp(logits[r, cells] - top).sum())
                out[own] -= np.float32(norm)
        if self.hole_weight:
            size = np.asarray(cands.size)[i]
            for c in slots:
                own = slot[i] == c
                j = i[own]
                out[j] -= self.hole_weight * hole_volumes(
                    heightmaps[c], np.asarray(cands.x)[j], np.asarray(cands.y)[j],
                    np.asarray(cands.z)[j], size[own, 0], size[own, 1])
        return out

    def _candidate_scores(self, heightmaps: np.ndarray, obs: dict, cands, mask: np.ndarray,
                          slot: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """scores() for a candidate-set actor: one pass per container with something feasible,
        over (up to network.max_candidates of) its feasible candidates."""
        out = np.full(len(cands.x), -np.inf, np.float32)
        size = (heightmaps.shape[1], heightmaps.shape[2], self.size[2])
        k = int(self.config.network.max_candidates)
        for c in slots:
            state, filled, index = encode(heightmaps[c], obs['box'], cands, mask & (slot == c),
                                          size, k)
            n = int(filled.sum())  # the filled slots come first: pass only those
            state = state[:len(state) - (k - n) * FEATURES]
            with torch.no_grad():
                logits, _ = self.net(torch.from_numpy(state)[None],
                                     torch.from_numpy(filled[:n])[None], size[:2], value=False)
            logits = logits[0].numpy()
            j = index[:n]
            if len(slots) > 1 and self.container_score == 'log-softmax':
                top = logits.max()
                logits = logits - (top + np.log(np.exp(logits - top).sum()))
            out[j] = logits
            if self.hole_weight:
                sz = np.asarray(cands.size)[j]
                out[j] -= self.hole_weight * hole_volumes(
                    heightmaps[c], np.asarray(cands.x)[j], np.asarray(cands.y)[j],
                    np.asarray(cands.z)[j], sz[:, 0], sz[:, 1])
        return out

    def select(self, obs: dict, info: dict) -> tuple[int, float]:
        scores = self.scores(obs, info)
        if not np.isfinite(scores).any():
            raise ValueError('MapPolicy.select: no valid candidate in info["action_mask"]')
        action = int(np.argmax(scores))
        return action, float(scores[action])
