"""The predictions file: one row per pose hypothesis, BOP results columns first.

Format (CSV with a header line)::

    scene_id,im_id,obj_id,score,R,t,time[,<extra columns>]

exactly as the BOP toolkit writes results: ``R`` is 9 numbers row-major and
``t`` 3 numbers in millimetres, each space-separated; ``score`` is the
detector confidence; ``time`` the image's processing time in seconds (-1 if
unknown). Extra numeric columns follow; those the strategies use:

    visib_ratio  visible mask / amodal silhouette at the estimated pose (0..1)
    height_mm    up_cam . t, height of the object origin along gravity, mm,
                 relative to the camera (larger = higher)
    gt_id        index into scene_gt (files made from ground truth only)

Any other extra column is read as a float attribute and kept. A file with only
the BOP columns evaluates the strategies that need nothing more.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
BOP_COLUMNS = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
MM_TO_M = 1e-3


@dataclass(frozen=True)
class Candidates:
    """The pose hypotheses of one image (struct of arrays, file order)."""

    rotations: F64  # (n, 3, 3)
    translations: F64  # (n, 3) metres
    scores: F64  # (n,)
    attrs: Mapping[str, F64] = field(default_factory=dict)  # each (n,)

    def __post_init__(self) -> None:
        n = len(self.scores)
        if self.rotations.shape != (n, 3, 3) or self.translations.shape != (n, 3):
            raise ValueError("Candidates: rotations/translations/scores disagree in length")
        for name, values in self.attrs.items():
            if values.shape != (n,):
                raise ValueError(
                    f"Candidates: attribute {name!r} has shape {values.shape}, want ({n},)"
                )

    def __len__(self) -> int:
        return len(self.scores)

    def take(self, index: NDArray[np.int64]) -> Candidates:
        idx = np.asarray(index, dtype=np.int64)
        return Candidates(
            self.rotations[idx],
            self.translations[idx],
            self.scores[idx],
            {k: v[idx] for k, v in self.attrs.items()},
        )

    @staticmethod
    def empty(attr_names: Iterable[str] = ()) -> Candidates:
        return Candidates(
            np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), {a: np.zeros(0) for a in attr_names}
        )


@dataclass(frozen=True)
class Predictions:
    by_image: dict[tuple[int, int], Candidates]
    columns: tuple[str, ...]  # the extra columns the file has
    times: dict[tuple[int, int], float]

    def get(self, key: tuple[int, int]) -> Candidates:
        return self.by_image.get(key) or Candidates.empty(self.columns)


def _floats(text: str, n: int, what: str, where: str) -> list[float]:
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        raise ValueError(f"{where}: {what} {text!r} is not {n} numbers") from None
    if len(values) != n or not all(np.isfinite(values)):
        raise ValueError(f"{where}: {what} must be {n} finite numbers, got {text!r}")
    return values


def read_predictions(path: Path) -> Predictions:
    if not path.is_file():
        raise FileNotFoundError(f"predictions file {path} does not exist")
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header[: len(BOP_COLUMNS)]) != BOP_COLUMNS:
            raise ValueError(
                f"{path}: the header must start with {','.join(BOP_COLUMNS)} (BOP results format)"
            )
        extra = tuple(h.strip() for h in header[len(BOP_COLUMNS) :])
        rows: dict[tuple[int, int], list[tuple[list[float], list[float], float, list[float]]]] = {}
        times: dict[tuple[int, int], float] = {}
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            where = f"{path}:{line_no}"
            if len(row) != len(header):
                raise ValueError(f"{where}: {len(row)} fields, the header has {len(header)}")
            try:
                key = (int(row[0]), int(row[1]))
                score, time = float(row[3]), float(row[6])
                ext = [float(v) if v.strip() else np.nan for v in row[len(BOP_COLUMNS) :]]
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None
            rot = _floats(row[4], 9, "R", where)
            trans = _floats(row[5], 3, "t", where)
            rows.setdefault(key, []).append((rot, trans, score, ext))
            times[key] = time
    by_image = {}
    for key, items in rows.items():
        by_image[key] = Candidates(
            np.array([r for r, _, _, _ in items]).reshape(-1, 3, 3),
            np.array([t for _, t, _, _ in items]).reshape(-1, 3) * MM_TO_M,
            np.array([s for _, _, s, _ in items], dtype=np.float64),
            {
                name: np.array([e[j] for _, _, _, e in items], dtype=np.float64)
                for j, name in enumerate(extra)
            },
        )
    return Predictions(by_image, extra, times)


def _num(v: float) -> str:
    return repr(float(v))


def write_predictions(
    path: Path,
    images: Iterable[tuple[tuple[int, int], Candidates, float]],
    *,
    obj_id: int = 1,
    columns: tuple[str, ...] = (),
) -> int:
    """Write ``((scene_id, im_id), candidates, seconds)`` per image; returns the row count."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    n = 0
    with tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow([*BOP_COLUMNS, *columns])
        for (scene_id, im_id), cands, seconds in images:
            for i in range(len(cands)):
                r = " ".join(_num(v) for v in cands.rotations[i].ravel())
                t = " ".join(_num(v) for v in cands.translations[i] * 1000.0)
                ext = [_num(cands.attrs[c][i]) for c in columns]
                writer.writerow(
                    [scene_id, im_id, obj_id, _num(cands.scores[i]), r, t, _num(seconds), *ext]
                )
                n += 1
    tmp.replace(path)
    return n
