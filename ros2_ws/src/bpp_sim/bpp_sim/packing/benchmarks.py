"""The literature's benchmark settings as named presets (`bpp pack / eval --benchmark NAME`).

A preset fixes every setting its paper fixes: dataset, container, stability rule,
orientations, candidate positions, boxes visible, one bin and the episode's end. A published
figure is only comparable with a run under its own preset; `apply_benchmark` refuses a flag
that contradicts the preset instead of letting it change the setting quietly.

The published figures are from ../shared/anchors.md (each paper's own table), with the rule
each was measured under.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from bpp_sim.packing.stability import check_rule

# Settings every literature preset shares: one bin, the episode ends at the first box that
# fits nowhere, only the current box visible.
_ONE_BIN = {'containers': 1, 'multi_container': 'off', 'on_unplaceable': 'end',
            'lookahead': 0}


@dataclass(frozen=True)
class Published:
    method: str
    utilization: str   # % as the paper prints it (a range or several figures)
    rule: str          # the rule it was measured under
    note: str = ''


@dataclass(frozen=True)
class Benchmark:
    name: str
    what: str
    dataset: str                          # bpp_sim.packing.datasets generator
    container: tuple[float, float, float]  # in `unit`
    unit: str                             # 'cells' | 'm'
    sequence_length: str                  # as the setting defines it
    flags: dict[str, Any]                 # argparse dest -> value
    published: tuple[Published, ...] = field(default_factory=tuple)


def _aaai(name: str, dataset: str, what: str, cdrl: str, measured: str,
          length: str) -> Benchmark:
    return Benchmark(
        name, what, dataset, (10, 10, 10), 'cells', length,
        {'stability': 'cdrl', 'orientations': 'none', 'candidates': 'grid', **_ONE_BIN},
        (Published('CDRL (AAAI 2021), no rotation', cdrl, 'cdrl'),
         Published('CDRL\'s pretrained model on its published test set (1,000 sequences)',
                   measured, 'cdrl', 'run on this machine kind, anchors.md')))


BENCHMARKS: dict[str, Benchmark] = {b.name: b for b in (
    Benchmark('pct-setting1', 'PCT (ICLR 2022) setting 1: RS-125, stability checked, yaw',
              'rs125', (10, 10, 10), 'cells', '150 boxes',
              {'stability': 'stack', 'orientations': 'yaw', 'candidates': 'grid', **_ONE_BIN},
              (Published('PCT (ICLR 2022)', '76.0 (76.6 in a later re-run)', 'stack'),
               Published('GOPT (RA-L 2024)', '76.1', 'stack'),
               Published('CDRL, as PCT ran it', '70.9-74.1', 'stack'),
               Published('PCT\'s heuristics DBL / HM / random', '61.4 / 56.5 / 37.4', 'stack',
                         'run on this machine kind, anchors.md'))),
    _aaai('cdrl-cut2', 'cut-2', 'CDRL (AAAI 2021) CUT-2: cut items, each after its supports',
          '66.9', '65.7', 'the cut\'s items'),
    _aaai('cdrl-cut1', 'cut-1', 'CDRL (AAAI 2021) CUT-1: cut items ordered by bottom z',
          '73.4', '75.0', 'the cut\'s items'),
    _aaai('cdrl-rs', 'aaai-rs', 'CDRL (AAAI 2021) RS: edges uniform 2..5',
          '50.5', '48.8', '150 boxes (generated); the test file\'s own length'),
    Benchmark('cell', 'this cell: metric cut parcels, 1.2 x 0.8 x 0.8 m at 1 cm, 2 cm margin',
              'metric-cut', (1.2, 0.8, 0.8), 'm', 'the cut\'s parcels',
              {'stability': 'com', 'orientations': 'yaw', 'candidates': 'extreme',
               'placement_margin': 0.02, 'resolution': 0.01, 'containers': 1,
               'multi_container': 'off', 'on_unplaceable': 'end', 'lookahead': 1}),
)}


def benchmark(name: str) -> Benchmark:
    """The preset of that name; ValueError naming the presets when unknown."""
    if name not in BENCHMARKS:
        raise ValueError(f'unknown benchmark {name!r}; choose from {", ".join(BENCHMARKS)}')
    return BENCHMARKS[name]


def _same(dest: str, a: Any, b: Any) -> bool:
    if dest == 'stability':
        return check_rule(a) == check_rule(b)  # pct is stack
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(float(a) - float(b)) < 1e-12
    return a == b


def flag(dest: str) -> str:
    return '--' + dest.replace('_', '-')


def apply_benchmark(name: str | None, given: dict[str, Any],
                    defaults: dict[str, Any]) -> dict[str, Any]:
    """Every flag's value: the preset's where `name` fixes it, else the one given (not None),
    else its default. ValueError naming both when a given flag contradicts the preset.

    given / defaults: argparse dest -> value, for the flags a command has (a preset's flags
    the command lacks are ignored)."""
    values = {k: given.get(k) if given.get(k) is not None else v for k, v in defaults.items()}
    if name is None:
        return values
    preset = benchmark(name)
    for dest, value in preset.flags.items():
        if dest not in defaults:
            continue
        mine = given.get(dest)
        if mine is not None and not _same(dest, mine, value):
            raise ValueError(f'{flag(dest)} {mine} contradicts --benchmark {name}, which sets '
                             f'{flag(dest)} {value}')
        values[dest] = value
    return values


def check_container(name: str, container: tuple[float, ...], unit: str, source: str) -> None:
    """ValueError unless a sequence's container is the preset's (source names the file)."""
    preset = benchmark(name)
    if unit != preset.unit or any(abs(float(a) - float(b)) > 1e-9
                                  for a, b in zip(container, preset.container)):
        size = ' x '.join(f'{c:g}' for c in preset.container)
        raise ValueError(f'{source}: container {" x ".join(f"{c:g}" for c in container)} '
                         f'{unit} is not --benchmark {name}\'s {size} {preset.unit}')
