"""Published test sets in other projects' formats, read into `Sequence`s.

CDRL (Zhao et al., AAAI 2021) publishes its test sets as torch files (`dataset/cut_2.pt`,
`cut_1.pt`, `rs.pt`): a list with one list per sequence of [x, y, z] item sizes in cells of
its 10 x 10 x 10 bin. Its cut generator pads a sequence with the bin's own size once the cut
is used up, so trailing [10, 10, 10] entries are end markers, not items.
"""

from __future__ import annotations

from pathlib import Path

from bpp_sim.packing.sequence import Box, Sequence, SequenceError

CDRL_BIN = (10, 10, 10)


def _cell(value, what: str) -> int:
    if hasattr(value, 'item'):  # a 0-d tensor
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            float(value) != int(value):
        raise ValueError(f'{what}: {value!r} is not a whole number of cells')
    return int(value)


def cdrl_sequences(data, source: str = '<data>') -> list[Sequence]:
    """Sequences from CDRL's nested lists ([[ [x, y, z], ...], ...]; tensors accepted),
    trailing end markers dropped. ValueError naming the sequence and item when malformed."""
    if hasattr(data, 'tolist'):
        data = data.tolist()
    if not isinstance(data, (list, tuple)) or not data:
        raise ValueError(f'{source}: expected a non-empty list of sequences, got '
                         f'{type(data).__name__}')
    out = []
    for i, items in enumerate(data):
        if hasattr(items, 'tolist'):
            items = items.tolist()
        if not isinstance(items, (list, tuple)):
            raise ValueError(f'{source}: sequence {i} is a {type(items).__name__}, not a list '
                             f'of [x, y, z] items')
        sizes = []
        for j, item in enumerate(items):
            if hasattr(item, 'tolist'):
                item = item.tolist()
            if not isinstance(item, (list, tuple)) or len(item) != 3:
                raise ValueError(f'{source}: sequence {i} item {j}: expected [x, y, z], got '
                                 f'{item!r}')
            sizes.append(tuple(_cell(v, f'{source}: sequence {i} item {j}') for v in item))
        while sizes and sizes[-1] == CDRL_BIN:
            sizes.pop()
        if not sizes:
            raise ValueError(f'{source}: sequence {i} holds no item before its end markers')
        try:
            out.append(Sequence(CDRL_BIN, [Box(f'b{j}', s) for j, s in enumerate(sizes)],
                                meta={'source': source, 'index': i, 'format': 'cdrl'}))
        except SequenceError as exc:
            raise ValueError(f'{source}: sequence {i}: {exc}') from None
    return out


def load_cdrl(path: str | Path) -> list[Sequence]:
    """A CDRL test-set file. Read with torch.load(weights_only=True): plain lists, numbers and
    tensors only, never an arbitrary pickle."""
    import pickle

    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'CDRL test set {path} does not exist')
    try:
        data = torch.load(path, map_location='cpu', weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as exc:
        raise ValueError(f'{path}: not a CDRL test-set file readable as plain data '
                         f'({str(exc).splitlines()[0]})') from None
    return cdrl_sequences(data, str(path))
