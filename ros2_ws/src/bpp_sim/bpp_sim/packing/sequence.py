"""Box sequences: the `Box` and `Sequence` records, JSON and CSV load/save, validation.

JSON: {"container": {"size": [L, W, H]}, "unit": "m"?, "boxes": [{"id": "b0", "size": [l, w, h],
"mass": m?}, ...]}. Units are cells (integers) unless "unit" is "m".
CSV (users' own data): a header `id,l,w,h[,mass]`, one box a row; the container comes from a
comment line `# container: L W H` (and `# unit: m`) or from the caller.
Every problem is a `SequenceError` naming the file and the row; nothing is skipped.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from itertools import permutations
import json
import math
from pathlib import Path
from typing import Any

UNITS = ('cells', 'm')


class SequenceError(ValueError):
    """A sequence file or record that cannot be used, with where and why."""


@dataclass(frozen=True)
class Box:
    id: str
    size: tuple[float, float, float]
    mass: float | None = None

    @property
    def volume(self) -> float:
        return self.size[0] * self.size[1] * self.size[2]


@dataclass
class Sequence:
    """Boxes in arrival order and the container they go into (in `unit`: cells or m)."""

    container: tuple[float, float, float]
    boxes: list[Box]
    unit: str = 'cells'
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def metric(self) -> bool:
        return self.unit == 'm'

    def to_dict(self) -> dict:
        out: dict[str, Any] = {'container': {'size': list(self.container)}}
        if self.unit != 'cells':
            out['unit'] = self.unit
        if self.meta:
            out['meta'] = self.meta
        out['boxes'] = [_box_dict(b) for b in self.boxes]
        return out


def _box_dict(box: Box) -> dict:
    d: dict[str, Any] = {'id': box.id, 'size': list(box.size)}
    if box.mass is not None:
        d['mass'] = box.mass
    return d


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            value = float(str(value).strip())
        except ValueError:
            raise SequenceError(f'{what}: {value!r} is not a number') from None
    value = float(value)
    if not math.isfinite(value):
        raise SequenceError(f'{what}: {value!r} is not a finite number')
    return value


def _size(values: Any, what: str, unit: str) -> tuple[float, float, float]:
    if not isinstance(values, (list, tuple)) or len(values) != 3:
        raise SequenceError(f'{what}: size must be three numbers [l, w, h], got {values!r}')
    out = []
    for axis, v in zip('lwh', values):
        n = _number(v, f'{what} {axis}')
        if n <= 0:
            raise SequenceError(f'{what} {axis}: size must be positive, got {v!r}')
        if unit == 'cells':
            if n != int(n):
                raise SequenceError(f'{what} {axis}: {v!r} is not a whole number of cells '
                                    f'(metric data needs "unit": "m")')
            n = int(n)
        out.append(n)
    return tuple(out)


def validate(seq: Sequence) -> None:
    """Raise SequenceError for the first thing wrong; normalise numbers in place."""
    if seq.unit not in UNITS:
        raise SequenceError(f'unit must be one of {UNITS}, got {seq.unit!r}')
    seq.container = _size(seq.container, 'container', seq.unit)
    seen: set[str] = set()
    fixed = []
    for i, box in enumerate(seq.boxes):
        where = f'box {i} ({box.id!r})' if isinstance(box, Box) else f'box {i}'
        if not isinstance(box, Box):
            raise SequenceError(f'{where}: not a Box')
        if not isinstance(box.id, str) or not box.id:
            raise SequenceError(f'{where}: id must be a non-empty string')
        if box.id in seen:
            raise SequenceError(f'{where}: duplicate id {box.id!r}')
        seen.add(box.id)
        size = _size(box.size, where, seq.unit)
        mass = None
        if box.mass is not None:
            mass = _number(box.mass, f'{where} mass')
            if mass <= 0:
                raise SequenceError(f'{where} mass: must be positive, got {box.mass!r}')
        if not any(all(s <= c for s, c in zip(p, seq.container))
                   for p in permutations(size)):
            raise SequenceError(f'{where}: size {list(size)} is larger than the container '
                                f'{list(seq.container)} in every orientation')
        fixed.append(Box(box.id, size, mass))
    seq.boxes = fixed


def from_dict(data: Any, source: str = '<dict>') -> Sequence:
    """A Sequence from the parsed JSON format; errors are prefixed with source."""
    try:
        if not isinstance(data, dict):
            raise SequenceError('top level must be an object with "container" and "boxes"')
        container = data.get('container')
        if not isinstance(container, dict) or 'size' not in container:
            raise SequenceError('missing "container": {"size": [L, W, H]}')
        boxes_raw = data.get('boxes')
        if not isinstance(boxes_raw, list):
            raise SequenceError('missing "boxes": [...] list')
        unit = data.get('unit', 'cells')
        boxes = []
        for i, b in enumerate(boxes_raw):
            if not isinstance(b, dict) or 'size' not in b:
                raise SequenceError(f'box {i}: must be an object with "size"')
            box_id = b.get('id', f'b{i}')
            boxes.append(Box(str(box_id), b['size'], b.get('mass')))
        return Sequence(container['size'], boxes, unit, dict(data.get('meta', {})))
    except SequenceError as exc:
        raise SequenceError(f'{source}: {exc}') from None


def load_json(path: str | Path) -> Sequence:
    try:
        with open(path, encoding='utf-8') as f:
            data = json.load(f)
    except json.JSONDecodeError as exc:
        raise SequenceError(f'{path}: not valid JSON ({exc})') from None
    except OSError as exc:
        raise SequenceError(f'{path}: cannot read ({exc.strerror})') from None
    return from_dict(data, str(path))


def save_json(seq: Sequence, path: str | Path) -> None:
    with open(path, 'w', encoding='utf-8') as f:
        json.dump(seq.to_dict(), f, indent=1)
        f.write('\n')


def load_csv(path: str | Path, container: tuple[float, float, float] | None = None,
             unit: str | None = None) -> Sequence:
    """Boxes from `id,l,w,h[,mass]` rows; container from the arguments or `# container:`."""
    try:
        with open(path, encoding='utf-8', newline='') as f:
            lines = f.read().splitlines()
    except OSError as exc:
        raise SequenceError(f'{path}: cannot read ({exc.strerror})') from None
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(lines, 1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith('#'):
            key, _, value = stripped[1:].partition(':')
            key = key.strip().lower()
            if key == 'container' and container is None:
                container = tuple(value.replace(',', ' ').split())
            elif key == 'unit' and unit is None:
                unit = value.strip()
            continue
        rows.append((lineno, next(csv.reader([line]))))
    if container is None:
        raise SequenceError(f'{path}: no container size (add a line "# container: L W H" '
                            f'or pass --container)')
    if not rows:
        raise SequenceError(f'{path}: no header row "id,l,w,h[,mass]"')
    header = [h.strip().lower() for h in rows[0][1]]
    if header[:4] != ['id', 'l', 'w', 'h'] or header[4:] not in ([], ['mass']):
        raise SequenceError(f'{path} line {rows[0][0]}: header must be id,l,w,h[,mass], '
                            f'got {",".join(header)}')
    boxes = []
    for lineno, cells in rows[1:]:
        if len(cells) != len(header):
            raise SequenceError(f'{path} line {lineno}: expected {len(header)} fields '
                                f'({",".join(header)}), got {len(cells)}')
        mass = cells[4].strip() if len(cells) > 4 and cells[4].strip() else None
        boxes.append((lineno, Box(cells[0].strip(), tuple(c.strip() for c in cells[1:4]),
                                  mass)))
    try:
        return Sequence(container, [b for _, b in boxes], unit or 'cells')
    except SequenceError as exc:
        # Point at the file line rather than the box index.
        msg = str(exc)
        if msg.startswith('box '):
            index = int(msg.split()[1])
            msg = f'line {boxes[index][0]}: {msg}'
        raise SequenceError(f'{path} {msg}' if msg.startswith('line') else f'{path}: {msg}') \
            from None


def save_csv(seq: Sequence, path: str | Path) -> None:
    with_mass = any(b.mass is not None for b in seq.boxes)
    with open(path, 'w', encoding='utf-8', newline='') as f:
        f.write(f'# container: {" ".join(str(c) for c in seq.container)}\n')
        if seq.unit != 'cells':
            f.write(f'# unit: {seq.unit}\n')
        w = csv.writer(f, lineterminator='\n')
        w.writerow(['id', 'l', 'w', 'h'] + (['mass'] if with_mass else []))
        for b in seq.boxes:
            row = [b.id, *b.size]
            if with_mass:
                row.append('' if b.mass is None else b.mass)
            w.writerow(row)


def load(path: str | Path, container: tuple[float, float, float] | None = None,
         unit: str | None = None) -> Sequence:
    """Load a .json or .csv sequence file (by extension)."""
    suffix = Path(path).suffix.lower()
    if suffix == '.csv':
        return load_csv(path, container, unit)
    if suffix == '.json':
        return load_json(path)
    raise SequenceError(f'{path}: unknown sequence format {suffix!r} (use .json or .csv)')


def save(seq: Sequence, path: str | Path) -> None:
    if Path(path).suffix.lower() == '.csv':
        save_csv(seq, path)
    else:
        save_json(seq, path)
