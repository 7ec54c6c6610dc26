"""Joint positions as text tables: CSV or whitespace-separated, T rows of J x 3 numbers, with or
without a header row, and optionally a leading frame-number or time column."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from bridge.errors import MotionFormatError

__all__ = ["Table", "read_table"]

_TIME = re.compile(r"^(time|timestamp|sec|t$)", re.IGNORECASE)  # "time", "Time (s)", "timestamp", "t"
_FRAME = re.compile(r"^(frame|index|idx|#|n$)", re.IGNORECASE)


@dataclass
class Table:
    """values (T, C) float64 after any frame or time column; fps from a time column, else None;
    note: what was taken from the header or the first column."""

    values: np.ndarray
    fps: float | None
    note: str


def _split(line: str, sep: str | None) -> list[str]:
    return [t.strip() for t in (line.split(sep) if sep else line.split())]


def _number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def read_table(path) -> Table:
    """Read a CSV (``,`` or ``;``), tab- or space-separated table of numbers. A first row with a
    word in it is a header. A first column named like ``frame`` or ``time`` (or, without a
    header, one of whole numbers counting up by one, or of times rising in equal steps, when
    the other columns come in threes) is taken out: a time column gives the frame rate."""
    try:
        text = open(path, encoding="utf-8-sig").read()
    except UnicodeDecodeError as e:
        raise MotionFormatError(f"{path}: not a text table (byte {e.start} is not UTF-8)") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise MotionFormatError(f"{path}: an empty table")
    first = lines[0]
    sep = next((s for s in (",", ";", "\t") if s in first), None)
    header = None
    if not all(_number(t) for t in _split(first, sep) if t):
        header, lines = _split(first, sep), lines[1:]
    rows = []
    for n, line in enumerate(lines):
        cells = [c for c in _split(line, sep)]
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            bad = next(c for c in cells if not _number(c))
            raise MotionFormatError(f"{path}: row {n + 1 + (header is not None)}: {bad!r} is not a number") from None
        if len(rows[-1]) != len(rows[0]):
            raise MotionFormatError(f"{path}: row {n + 1 + (header is not None)}: expected {len(rows[0])} values "
                                    f"like the first row, found {len(rows[-1])}")
    if not rows:
        raise MotionFormatError(f"{path}: a header but no rows of numbers")
    values = np.array(rows, dtype=np.float64)
    if not np.isfinite(values).all():
        r, c = np.argwhere(~np.isfinite(values))[0]
        raise MotionFormatError(f"{path}: row {r + 1}, column {c + 1}: expected a finite number, found {values[r, c]}")
    fps, note = None, "no frame or time column"
    first_col = values[:, 0]
    steps = np.diff(first_col)
    name = header[0] if header else ""
    is_time = bool(_TIME.match(name)) or (not header and values.shape[1] % 3 == 1 and len(steps) > 0
                                         and (steps > 0).all() and np.ptp(steps) <= 1e-3 * steps.mean()
                                         and not np.allclose(steps, 1.0))
    is_frame = bool(_FRAME.match(name)) or (not header and values.shape[1] % 3 == 1 and len(steps) > 0
                                           and np.allclose(steps, 1.0) and np.allclose(first_col, first_col.round()))
    if is_time:
        if len(steps) == 0 or not (steps > 0).all():
            raise MotionFormatError(f"{path}: column {name or 1} (time): expected times that rise from row to row")
        fps, note = round(1.0 / float(np.median(steps)), 3), f"the frame rate from column {name or 1} (time)"
        values = values[:, 1:]
    elif is_frame:
        values, note = values[:, 1:], f"column {name or 1} taken as frame numbers"
    return Table(values, fps, note)
