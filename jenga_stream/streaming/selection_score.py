"""Streaming evaluation: the picks of a run scored against the recording's ground truth.

Each frame that carries truth (the live-like source, our recordings) is scored as one
image of the benchmark protocol (SPEC section 7, ``jenga_stream.evaluation``): the
frame's picks, best first, against its graspable bricks; ADD-S and MSSD, Hungarian
matching, thresholds 0.05..0.50 x diameter. Only running sums are kept, so a day-long
replay costs no memory. Precision is micro over the frames, as in ``evaluate``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from jenga_stream.evaluation.errors import ErrorModel
from jenga_stream.evaluation.matching import THRESHOLDS, match_image, protocol_errors
from jenga_stream.results import FrameResult
from jenga_stream.streaming.frames import FrameTruth


@dataclass
class SelectionScore:
    model: ErrorModel
    frames: int = 0  # frames with truth that the pipeline processed
    with_pick: int = 0
    selected: int = 0
    top1_ok: int = 0
    tp_adds: np.ndarray = field(default_factory=lambda: np.zeros(len(THRESHOLDS), np.int64))
    tp_mssd: np.ndarray = field(default_factory=lambda: np.zeros(len(THRESHOLDS), np.int64))

    def update(self, result: FrameResult, truth: FrameTruth) -> None:
        picks = result.selection.picks
        gt = np.asarray(truth.cam_from_obj).reshape(-1, 4, 4)[np.asarray(truth.graspable, bool)]
        est = np.array([pk.cam_from_obj for pk in result.picks]).reshape(-1, 4, 4)  # as handed out
        e_adds, e_mssd = protocol_errors(
            self.model, est[:, :3, :3], est[:, :3, 3], gt[:, :3, :3], gt[:, :3, 3]
        )
        m = match_image(e_adds, e_mssd, self.model.diameter)
        self.frames += 1
        self.with_pick += int(len(picks) > 0)
        self.selected += m.n_selected
        self.top1_ok += int(m.top1_ok)
        self.tp_adds += m.tp_adds
        self.tp_mssd += m.tp_mssd

    def as_dict(self) -> dict[str, float | int]:
        if self.frames == 0:
            return {"frames": 0}
        n = max(self.selected, 1)  # nothing selected: every TP sum is 0, precision 0
        ap_a = float((self.tp_adds / n).mean())
        ap_m = float((self.tp_mssd / n).mean())
        return {
            "frames": self.frames,
            "picks": self.selected,
            "ap_adds": ap_a,
            "ap_mssd": ap_m,
            "map": (ap_a + ap_m) / 2,
            "precision_adds_0.1d": float(self.tp_adds[1] / n),
            "top1_success": self.top1_ok / self.frames,
            "coverage": self.with_pick / self.frames,
        }
