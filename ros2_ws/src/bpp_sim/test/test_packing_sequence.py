"""Sequence files (JSON, CSV): round trips and the documented errors; datasets."""

import json

import numpy as np
import pytest

from bpp_sim.packing import datasets
from bpp_sim.packing.sequence import (Box, Sequence, SequenceError, load, save)


def test_json_and_csv_round_trip(tmp_path):
    seq = Sequence((1.2, 0.8, 0.8), [Box('a', (0.3, 0.2, 0.1), 1.5), Box('b', (0.1, 0.1, 0.1))],
                   unit='m')
    for name in ('s.json', 's.csv'):
        save(seq, tmp_path / name)
        back = load(tmp_path / name)
        assert back.container == seq.container and back.unit == 'm'
        assert back.boxes == seq.boxes


@pytest.mark.parametrize('size, message', [
    ([0, 1, 1], 'must be positive'),
    ([-2, 1, 1], 'must be positive'),
    (['x', 1, 1], 'is not a number'),
    ([float('nan'), 1, 1], 'not a finite number'),
    ([11, 11, 1], 'larger than the container'),
    ([1.5, 1, 1], 'not a whole number of cells'),
    ([1, 1], 'three numbers'),
])
def test_bad_json_box_names_the_box(tmp_path, size, message):
    path = tmp_path / 'bad.json'
    data = {'container': {'size': [10, 10, 10]},
            'boxes': [{'id': 'ok', 'size': [1, 1, 1]}, {'id': 'oops', 'size': size}]}
    path.write_text(json.dumps(data))
    with pytest.raises(SequenceError, match=message) as err:
        load(path)
    assert "box 1 ('oops')" in str(err.value) and 'bad.json' in str(err.value)


@pytest.mark.parametrize('row, message', [
    ('b,0,1,1', 'must be positive'),
    ('b,abc,1,1', 'is not a number'),
    ('b,nan,1,1', 'not a finite number'),
    ('b,20,20,20', 'larger than the container'),
    ('b,1,1', 'expected 4 fields'),
    ('a,1,1,1', 'duplicate id'),
])
def test_bad_csv_row_names_the_line(tmp_path, row, message):
    path = tmp_path / 'bad.csv'
    path.write_text(f'# container: 10 10 10\nid,l,w,h\na,1,1,1\n{row}\n')
    with pytest.raises(SequenceError, match=message) as err:
        load(path)
    assert 'line 4' in str(err.value)


def test_csv_needs_a_container(tmp_path):
    path = tmp_path / 'c.csv'
    path.write_text('id,l,w,h\na,1,1,1\n')
    with pytest.raises(SequenceError, match='no container size'):
        load(path)
    assert load(path, container=(5, 5, 5)).container == (5, 5, 5)


def test_bad_files(tmp_path):
    (tmp_path / 'x.json').write_text('{nope')
    with pytest.raises(SequenceError, match='not valid JSON'):
        load(tmp_path / 'x.json')
    with pytest.raises(SequenceError, match='cannot read'):
        load(tmp_path / 'missing.json')
    with pytest.raises(SequenceError, match='unknown sequence format'):
        load(tmp_path / 'x.txt')
    (tmp_path / 'y.json').write_text('{"boxes": []}')
    with pytest.raises(SequenceError, match='missing "container"'):
        load(tmp_path / 'y.json')


def test_rs125_is_seeded_and_in_range():
    a, b = datasets.rs125(7), datasets.rs125(7)
    assert a.boxes == b.boxes and len(a.boxes) == 150
    sizes = np.array([bx.size for bx in a.boxes])
    assert sizes.min() == 1 and sizes.max() == 5
    assert datasets.rs125(8).boxes != a.boxes


@pytest.mark.parametrize('name', ['cut-1', 'cut-2'])
def test_cuts_fill_the_bin_exactly(name):
    for seed in range(5):
        seq = datasets.generate(name, seed)
        sizes = np.array([b.size for b in seq.boxes])
        assert sizes.min() >= 2 and sizes.max() <= 5
        assert sizes.prod(axis=1).sum() == 1000


def test_cut_orders():
    rng = np.random.default_rng(3)
    blocks = datasets.cut_blocks(rng, (10, 10, 10), 2, 5)
    z_order = datasets.order_blocks(rng, blocks, 'z')
    zs = [blocks[i][0][2] for i in z_order]
    assert zs == sorted(zs)
    below = datasets._rests_on(blocks)
    order = datasets.order_blocks(rng, blocks, 'support')
    seen = set()
    for i in order:
        assert below[i] <= seen
        seen.add(i)


def test_metric_cut_fills_the_container():
    seq = datasets.metric_cut(1)
    assert seq.unit == 'm' and seq.container == (1.2, 0.8, 0.8)
    assert sum(b.volume for b in seq.boxes) == pytest.approx(1.2 * 0.8 * 0.8)
    assert all(0.1 - 1e-9 <= s <= 0.4 + 1e-9 for b in seq.boxes for s in b.size)
    assert all(b.mass > 0 for b in seq.boxes)
