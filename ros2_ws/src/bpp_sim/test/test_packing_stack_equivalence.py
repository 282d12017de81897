"""The vectorised rules give exactly the answers of the reference implementation
(reference_stability.py, the code before the rewrite) on random states: heightmap rules on
every position of random heightmaps, and the stack rule's check on every candidate of states
built by random placements (own test done or not), plus the same masks in whole episodes."""

import numpy as np
from hypothesis import given, settings, strategies as st

import reference_stability as ref
from bpp_sim.packing import datasets
from bpp_sim.packing.candidates import drop_heights
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.stability import StackStructure, heightmap_stable, window_reduce


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 14), st.integers(2, 14),
       st.integers(1, 8), st.integers(1, 8), st.sampled_from([1, 3, 6]))
def test_window_reduce_is_the_sliding_window_max_and_min(seed, length, width, dx, dy, levels):
    rng = np.random.default_rng(seed)
    hm = rng.integers(0, levels, size=(length, width))
    dx, dy = min(dx, length), min(dy, width)
    view = np.lib.stride_tricks.sliding_window_view(hm, (dx, dy))
    assert np.array_equal(window_reduce(hm, dx, dy), view.max(axis=(2, 3)))
    assert np.array_equal(window_reduce(hm, dx, dy, np.minimum), view.min(axis=(2, 3)))


def _blocky_heightmap(rng, length, width, n_boxes, max_height):
    """Boxes dropped at random (tops at their drop height): overhangs, shared levels."""
    hm = np.zeros((length, width), dtype=np.int32)
    for _ in range(n_boxes):
        dx, dy = rng.integers(1, max(2, length // 2) + 1), rng.integers(1, max(2, width // 2) + 1)
        x, y = rng.integers(0, length - dx + 1), rng.integers(0, width - dy + 1)
        hm[x:x + dx, y:y + dy] = hm[x:x + dx, y:y + dy].max() + rng.integers(1, max_height)
    return hm


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from([(10, 10), (30, 20), (60, 40)]),
       st.sampled_from(['com', 'support-ratio', 'flat']))
def test_heightmap_rules_match_the_reference(seed, shape, rule):
    rng = np.random.default_rng(seed)
    hm = _blocky_heightmap(rng, *shape, int(rng.integers(2, 12)), 4)
    for _ in range(3):
        dx, dy = int(rng.integers(1, shape[0] + 1)), int(rng.integers(1, shape[1] + 1))
        zmap = drop_heights(hm, dx, dy)
        xs, ys = (a.ravel() for a in np.indices(zmap.shape))
        zs = zmap[xs, ys]
        if rng.random() < 0.3:  # heights that are not the drop height: the general path
            zs = zs + rng.integers(-1, 2, size=zs.shape)
        expected = ref.heightmap_stable(rule, hm, xs, ys, zs, dx, dy, 0.7)
        assert np.array_equal(heightmap_stable(rule, hm, xs, ys, zs, dx, dy, 0.7), expected)


def test_com_on_exact_edges_matches_the_reference():
    """Contacts filling their bounding box with the centre exactly on the shrunk edge (the
    vectorised path must repeat the float test): a 10-wide support under a 1-cell offset."""
    for width in range(2, 21):
        hm = np.zeros((24, 24), dtype=np.int32)
        hm[:width, :width] = 3
        for dx in range(1, 24):
            zmap = drop_heights(hm, dx, dx)
            xs, ys = (a.ravel() for a in np.indices(zmap.shape))
            zs = zmap[xs, ys]
            assert np.array_equal(heightmap_stable('com', hm, xs, ys, zs, dx, dx),
                                  ref.heightmap_stable('com', hm, xs, ys, zs, dx, dx))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from([(10, 10, 10), (24, 16, 20)]),
       st.booleans())
def test_stack_check_matches_the_reference_on_random_structures(seed, size, masses):
    """Both structures get the same random placements (any rule: unstable stacks too), then
    every position of a random next box is checked, with and without its own test."""
    rng = np.random.default_rng(seed)
    length, width, height = size
    new, old = StackStructure((length, width)), ref.StackStructure((length, width))
    hm = np.zeros((length, width), dtype=np.int32)
    for _ in range(int(rng.integers(3, 25))):
        dx, dy = int(rng.integers(1, length // 2 + 1)), int(rng.integers(1, width // 2 + 1))
        dz = int(rng.integers(1, 4))
        x, y = int(rng.integers(0, length - dx + 1)), int(rng.integers(0, width - dy + 1))
        z = int(hm[x:x + dx, y:y + dy].max())
        if z + dz > height:
            continue
        mass = float(rng.uniform(0.1, 5.0)) if masses else float(dx * dy * dz)
        assert new.add(x, y, z, dx, dy, dz, mass) == old.add(x, y, z, dx, dy, dz, mass)
        hm[x:x + dx, y:y + dy] = z + dz
    assert new.all_stable == old.all_stable
    dx, dy = int(rng.integers(1, length // 2 + 1)), int(rng.integers(1, width // 2 + 1))
    mass = float(rng.uniform(0.1, 5.0))
    zmap = drop_heights(hm, dx, dy)
    own = ref.heightmap_stable('com', hm, *(a.ravel() for a in np.indices(zmap.shape)),
                               zmap.ravel(), dx, dy).reshape(zmap.shape)
    for x, y in zip(*np.nonzero(zmap > 0)):
        z = int(zmap[x, y])
        args = (int(x), int(y), z, dx, dy, 2, mass)
        assert new.check(*args) == old.check(*args)
        if own[x, y]:  # own_checked is only ever claimed after the com test passed
            assert new.check(*args, own_checked=True) == old.check(*args, own_checked=True)


def test_stack_episode_masks_match_the_reference():
    """Whole episodes under `stack` on the full grid: every step's mask is the reference's
    (its com test, then its structure's check), at 10x10 and at 120x80."""
    for seq, limit in [(datasets.rs125(s), None) for s in range(3)] + \
            [(datasets.metric_cut(0), 25)]:
        env = StructuredPacking(PackingConfig(stability='stack', candidates='grid')
                                .for_sequence(seq))
        obs, info = env.reset(options={'sequence': seq})
        ref_structure = ref.StackStructure(env.spec_grid.shape)
        height = env.config.container_size[2]
        done, steps = False, 0
        while not done and steps != limit:
            cands, mask = info['candidates'], info['action_mask']
            mass = float(env.masses[env.index])
            n = cands.count
            expected = np.zeros(len(mask), dtype=bool)
            for size in {tuple(int(v) for v in row) for row in cands.size[:n]}:
                idx = np.flatnonzero(np.all(cands.size[:n] == size, axis=1))
                xs, ys, zs = cands.x[idx], cands.y[idx], cands.z[idx]
                ok = (zs + size[2] <= height) & ref.heightmap_stable(
                    'com', env.heightmaps[0], xs, ys, zs, size[0], size[1])
                for j in np.flatnonzero(ok & (zs > 0)):
                    ok[j] = ref_structure.check(int(xs[j]), int(ys[j]), int(zs[j]), *size,
                                                mass, own_checked=True)
                expected[idx] = ok
            assert np.array_equal(mask, expected), (seq.meta, env.index)
            action = int(np.flatnonzero(mask)[0])  # first fit
            c = cands.at(action)
            ref_structure.add(c['x'], c['y'], c['z'], *c['size'], mass)
            obs, _, done, _, info = env.step(action)
            steps += 1
