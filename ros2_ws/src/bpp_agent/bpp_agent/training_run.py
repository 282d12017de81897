"""What every training loop here shares about its run directory and its process: seeding,
the per-episode CSV log (appended to on resume), atomic state files, and a graceful stop on
SIGTERM / SIGINT (the step finishes, everything is saved, the command returns)."""

from __future__ import annotations

import csv
import os
import random
import signal
import threading
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def open_log(path: Path, fields: Sequence[str], resume: bool) -> tuple[Any, Any]:
    """(file, csv writer) for train.csv: appended to when resuming a run that has one."""
    new = not (resume and path.is_file())
    log_file = open(path, 'w' if new else 'a', newline='', encoding='utf-8')
    writer = csv.writer(log_file)
    if new:
        writer.writerow(fields)
    return log_file, writer


def save_atomic(obj: Any, path: Path) -> None:
    """torch.save through a temporary file: a crash mid-write never leaves a truncated file."""
    tmp = path.with_suffix(path.suffix + '.tmp')
    torch.save(obj, tmp)
    os.replace(tmp, path)


class GracefulStop:
    """Between install() and restore() (or inside `with`), SIGTERM and SIGINT only set
    `requested` (main thread only; elsewhere signals are left alone)."""

    def __init__(self) -> None:
        self.signals: list[int] = []
        self._previous: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        return bool(self.signals)

    def install(self) -> 'GracefulStop':
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGTERM, signal.SIGINT):
                self._previous[signum] = signal.signal(
                    signum, lambda number, _frame: self.signals.append(number))
        return self

    def restore(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def __enter__(self) -> 'GracefulStop':
        return self.install()

    def __exit__(self, *exc: Any) -> None:
        self.restore()
