"""The plain-text files of tracking datasets, read and written the same way by evaluation and training.

- Box files: one ``x,y,w,h`` row per frame (ground truth, or a tracker's results). NaN rows are kept as NaN.
- Label files: integer values, one per frame or one per attribute, on one line or many (LaSOT's
  ``full_occlusion.txt``, GOT-10k's ``absence.label`` and ``cover.label``, UAV123's attribute flags).

Values are separated by commas, tabs, spaces or semicolons (OTB mixes them inside one file). Every error names
the file and the 1-based line. Torch-free.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Collection, Iterable, List, Optional

import numpy as np

from .errors import DatasetError

_SEPARATORS = re.compile(r"[,\t ;]+")
_INTEGER = re.compile(r"[+-]?\d+")


def _lines(path: Path) -> List[str]:
    """The file's lines without trailing blank ones."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise DatasetError(f"file {path} is missing") from None
    except OSError as exc:
        raise DatasetError(f"cannot read {path}: {exc.strerror}") from None
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    return lines


def _tokens(line: str) -> List[str]:
    return [t for t in _SEPARATORS.split(line.strip()) if t]


def read_boxes(path) -> np.ndarray:
    """Rows of four numbers as an N x 4 float64 array (``nan`` stays NaN, ``inf`` stays infinite)."""
    lines = _lines(path)
    if not lines:
        raise DatasetError(f"{path} is empty")
    rows = _SEPARATORS.sub(" ", "\n".join(lines)).split("\n")
    tokens = [row.split() for row in rows]
    for number, row in enumerate(tokens, 1):
        if len(row) != 4:
            raise DatasetError(
                f"{path} line {number}: expected 4 values x,y,w,h, found {len(row)}: {lines[number - 1].strip()!r}"
            )
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        for number, row in enumerate(tokens, 1):
            for value in row:
                try:
                    float(value)
                except ValueError:
                    raise DatasetError(
                        f"{path} line {number}: {value!r} is not a number in {lines[number - 1].strip()!r}"
                    ) from None
        raise


def read_labels(
    path, count: Optional[int] = None, allowed: Optional[Collection[int]] = None, what: str = "values"
) -> np.ndarray:
    """Every integer of a label file, in reading order, as a flat int64 array.

    count: the number of values the file must hold (``what`` names them in the error); allowed: the values
    permitted (e.g. 0 and 1 for flags).
    """
    values = []
    for number, line in enumerate(_lines(path), 1):
        for token in _tokens(line):
            if not _INTEGER.fullmatch(token):
                raise DatasetError(f"{path} line {number}: {token!r} is not an integer label")
            value = int(token)
            if allowed is not None and value not in allowed:
                raise DatasetError(
                    f"{path} line {number}: label {value} is not one of {', '.join(map(str, sorted(allowed)))}"
                )
            values.append(value)
    if count is not None and len(values) != count:
        raise DatasetError(f"{path} has {len(values)} labels, expected {count} ({what})")
    return np.array(values, dtype=np.int64)


def format_rows(rows: Iterable[Iterable[float]], fmt: str = "{:.4f}") -> str:
    """Box rows as the text of a box file (comma-separated, one row per line)."""
    return "".join(",".join(fmt.format(float(v)) for v in row) + "\n" for row in rows)


def box_line(box, score: float) -> str:
    """One line of a tracker's box file (cgtrack-track --output): x,y,w,h,score."""
    return ",".join(f"{v:.4f}" for v in (*box, score))
