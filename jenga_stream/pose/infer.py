"""The pose stage: boxes -> RoI crops -> network -> code images and masks -> PnP poses."""

from __future__ import annotations

import copy
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from jenga_stream.detections import Detections
from jenga_stream.detector.model import fuse_batchnorm
from jenga_stream.objects import ObjectModel, model_from_source
from jenga_stream.pose.config import PoseConfig
from jenga_stream.pose.decoding import (
    PoseEstimate,
    RoI,
    cells_uv,
    level_centres,
    prefix_points,
    read_codes,
    solve_pnp,
)
from jenga_stream.pose.depth import AreaDepthConfig, depth_scales
from jenga_stream.pose.masks import RoiMasks, Window
from jenga_stream.pose.model import RoiUNet
from jenga_stream.pose.poses import Poses
from jenga_stream.pose.refine import refine_poses
from jenga_stream.pose.samples import crop
from jenga_stream.pose.soft import CodeLevels, SoftRefineConfig, soft_points, subsample
from jenga_stream.runtime.choice import Runtime, choose
from jenga_stream.runtime.engines import GRAPH_BACKENDS, Engine, TorchEngine, graph_engine
from jenga_stream.weights_io import file_id, load_weights

WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "pose.pt"
# The mask-area depth correction (pose/depth.py) is off by default: after the soft
# refinement it costs the selection on val (ours top-1 0.862 without, 0.841 with;
# docs/pose.md, "Soft decoding"). ``AreaDepthConfig()`` still turns it on.
DEFAULT_AREA_DEPTH = AreaDepthConfig(enabled=False)


class PoseEstimator:
    def __init__(
        self,
        weights: Path | None = None,
        *,
        runtime: Runtime | None = None,
        max_points: int = 400,
        bit_margin: float = 0.25,
        min_bits: int = 7,
        reprojection_px: float = 10.0,
        refine_iterations: int = 10,  # as good as 20 on val, half the cost
        refine_on_all: bool = False,  # LM on the inliers among all cells: a wash on val
        decode_threads: int = 2,
        area_depth: AreaDepthConfig | None = None,
        read_hidden: bool = True,
        soft_refine: SoftRefineConfig | None = None,
    ) -> None:
        path = WEIGHTS if weights is None else Path(weights)
        blob = load_weights(path, "pose", required=("code_centres",))
        self.config = PoseConfig.from_dict(blob["config"])
        self.meta: dict[str, Any] = dict(blob.get("meta", {}))
        self.centres = blob["code_centres"].double().numpy()
        self.weights_id = file_id(path)
        model = RoiUNet(self.config.model)
        model.load_state_dict(blob["state_dict"])
        self.model = model.eval()  # the network as trained: fp32, BN unfolded
        self.runtime = choose() if runtime is None else runtime
        self.engine = self._engine(self.model)
        # an amodal net (PoseModelConfig.amodal) also gives codes where its brick is hidden;
        # False reads them under the visible mask only, as for a visible-only net
        self.read_hidden = read_hidden
        self.max_points = max_points
        # prefix decoding: a pixel's code is read only down to its first uncertain bit
        # (|p - 0.5| < bit_margin); a k-bit prefix names a group whose 3D point is the mean
        # of its leaves (groups are balanced, so a plain mean). Uncertain low bits would
        # only add noise around that same mean. Cells with fewer than ``min_bits`` sure
        # bits are left out. The defaults (margin 0.25, 7 bits, 10 px, 400 points) are the
        # best of bench/pose_decoding.py on 1000 val bricks (docs/pose.md).
        self.bit_margin, self.min_bits, self.reprojection_px = bit_margin, min_bits, reprojection_px
        self.refine_iterations = refine_iterations
        self.refine_on_all = refine_on_all
        self.level_centres = level_centres(self.centres)
        # the PnP pose refined on soft-decoded points (pose/soft.py, pose/refine.py)
        self.soft_refine = soft_refine or SoftRefineConfig()
        self.code_levels = CodeLevels.of(self.centres)
        # RoIs are decoded in a few threads: OpenCV's PnP and warpAffine release the GIL,
        # and the network, which uses every core, is done by then
        self.decode_threads = max(1, int(decode_threads))
        self._pool: ThreadPoolExecutor | None = None
        # the depth of each PnP pose corrected from its mask's area (pose/depth.py; off by default)
        self.area_depth = area_depth or DEFAULT_AREA_DEPTH
        source = dict(self.meta.get("object", {}))
        source.pop("name", None)
        self.object_model: ObjectModel = model_from_source(source)

    def close(self) -> None:
        """Stop the decoding threads (they start again at the next frame)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)

    def __enter__(self) -> PoseEstimator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @classmethod
    def with_refinements(
        cls, weights: Path | None = None, *, soft: bool = True, area: bool = False, **kw: Any
    ) -> PoseEstimator:
        """The pose stage with the soft refinement (pose/soft.py) and the mask-area depth
        correction (pose/depth.py) switched on or off, each at its default settings."""
        return cls(
            weights,
            soft_refine=SoftRefineConfig(enabled=soft),
            area_depth=AreaDepthConfig(enabled=area),
            **kw,
        )

    def _engine(self, model: RoiUNet) -> Engine:
        """Crops (N, S, S, 3) uint8 -> logits (N, C, n, n) on the runtime's backend."""
        rt, size = self.runtime, self.config.model.input_size
        if rt.backend in GRAPH_BACKENDS:
            return graph_engine(model, self.weights_id, rt, height=size, width=size)
        if rt.precision == "bf16":
            # the fast variant: BN folded, bf16 weights cast once, NHWC (as the detector)
            fast = fuse_batchnorm(copy.deepcopy(model)).to(  # type: ignore[call-overload]
                dtype=torch.bfloat16, memory_format=torch.channels_last
            )

            def bf16(crops: np.ndarray) -> list[np.ndarray]:
                x = torch.from_numpy(crops).permute(0, 3, 1, 2).float().div_(255.0)
                x = x.to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
                return [fast(x).float().numpy()]

            return TorchEngine(bf16, "torch bf16 (BN folded, NHWC)", fast)

        def fp32(crops: np.ndarray) -> list[np.ndarray]:
            x = torch.from_numpy(crops).permute(0, 3, 1, 2).float().div_(255.0)
            return [model(x).numpy()]

        return TorchEngine(fp32, "torch fp32 (eager)", model)

    def logits(self, rgb: np.ndarray, rois: list[RoI]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(visible-mask probabilities (N, n, n), bit logits (N, n, n, bits), channel last,
        code-region probabilities (N, n, n)) for the RoIs. The code region is where codes
        are read: the amodal mask for an amodal net (unless ``read_hidden`` is off), else
        the visible mask (the same array)."""
        m = self.config.model
        if not rois:
            z = np.zeros((0, m.output_size, m.output_size), np.float32)
            return z, np.zeros((0, m.output_size, m.output_size, m.bits), np.float32), z
        (logits,) = self.engine(np.stack([crop(rgb, r, m.input_size) for r in rois]))
        out = torch.from_numpy(logits)
        # bits channel last, a view: a cell's logits side by side (in memory too for the
        # NHWC model). The mask channel keeps its old path: sigmoid on another layout may
        # take another kernel and move a probability by one ulp across the 0.5 threshold
        bits = out.permute(0, 2, 3, 1)[..., 1 : 1 + m.bits]
        visible = torch.sigmoid(out[:, 0]).numpy()
        region = torch.sigmoid(out[:, -1]).numpy() if m.amodal and self.read_hidden else visible
        return visible, bits.numpy(), region

    def __call__(self, rgb: np.ndarray, camera_matrix: np.ndarray, boxes: Detections) -> Poses:
        h, w = rgb.shape[:2]
        n_out = self.config.model.output_size
        rois = [RoI.around(b) for b in boxes.xyxy]
        t0 = time.perf_counter()
        prob, bit_logits, region = self.logits(rgb, rois)
        t1 = time.perf_counter()
        # codes are read only where the mask is (a fifth to a half of the cells; for an
        # amodal net the whole brick, hidden parts included), for all RoIs at once; cells
        # come in C order, so RoI by RoI
        sel = region > 0.5
        which, rows, cols = np.nonzero(sel)
        cell_logits = bit_logits[sel]  # (cells, bits): a copy, taken once
        codes, depth = read_codes(cell_logits, self.bit_margin)
        code_img = np.full((len(rois), n_out, n_out), -1, np.int32)
        code_img[sel] = codes
        use = depth >= self.min_bits
        xyz = prefix_points(codes[use], depth[use], self.level_centres)
        uv = cells_uv(rois, n_out, which[use], rows[use], cols[use])
        bounds = np.searchsorted(which[use], np.arange(len(rois) + 1))
        windows = tuple(r.window(w, h) for r in rois)
        crops: list[NDArray[np.bool_]] = [np.zeros((0, 0), bool)] * len(rois)

        def decode(i: int) -> PoseEstimate:
            crops[i] = paste_window(prob[i], rois[i], windows[i])
            a, b = bounds[i], bounds[i + 1]
            return solve_pnp(
                uv[a:b],
                xyz[a:b],
                camera_matrix,
                max_points=self.max_points,
                reprojection_px=self.reprojection_px,
                refine_iterations=self.refine_iterations,
                refine_on_all=self.refine_on_all,
            )

        soft: SoftPoints | None = None
        if self.decode_threads > 1 and len(rois) > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.decode_threads, "pose-decode")
            pending = self._pool.map(decode, range(len(rois)))  # all submitted at once
            if self.soft_refine.enabled:  # needs no pose: done while the threads solve PnP
                soft = self._soft_points(rois, cell_logits, codes, depth, which, rows, cols)
            estimates = list(pending)
        else:
            estimates = [decode(i) for i in range(len(rois))]
        cam_from_obj = (
            np.stack([e.cam_from_obj for e in estimates]) if estimates else np.zeros((0, 4, 4))
        )
        ok = np.array([e.ok for e in estimates], bool)
        masks = RoiMasks((w, h), windows, tuple(crops))
        if self.soft_refine.enabled and ok.any():
            if soft is None:
                soft = self._soft_points(rois, cell_logits, codes, depth, which, rows, cols)
            cam_from_obj = self._refine_soft(soft, camera_matrix, cam_from_obj, ok)
        scales = depth_scales(
            self.object_model,
            cam_from_obj,
            ok,
            masks,
            camera_matrix,
            self.area_depth,
        )
        cam_from_obj[:, :3, 3] *= scales[:, None]
        t2 = time.perf_counter()
        return Poses(
            cam_from_obj,
            ok,
            np.array([e.n_inliers for e in estimates], np.int64),
            np.array([e.confidence for e in estimates], np.float64),
            masks,
            code_img,
            tuple(rois),
            {"network": 1000 * (t1 - t0), "pnp_and_masks": 1000 * (t2 - t1)},
        )

    def _soft_points(
        self,
        rois: list[RoI],
        cell_logits: np.ndarray,
        codes: np.ndarray,
        depth: np.ndarray,
        which: np.ndarray,
        rows: np.ndarray,
        cols: np.ndarray,
    ) -> SoftPoints:
        """Every code-region cell with at least ``soft_refine.min_bits`` sure bits (at most
        ``max_points`` a RoI), soft-decoded (pose/soft.py)."""
        cfg = self.soft_refine
        n_out = self.config.model.output_size
        use = np.flatnonzero(depth >= cfg.min_bits)
        use = use[subsample(which[use], len(rois), cfg.max_points, cfg.seed)]
        mean, cov = soft_points(
            cell_logits[use], codes[use], depth[use], self.code_levels, cfg.extra_bits
        )
        # a cell's position is uniform over its square (variance side^2 / 12), plus a
        # quarter pixel^2 for the image's own sampling
        cell = np.array([r.side / n_out for r in rois])
        return SoftPoints(
            uv=cells_uv(rois, n_out, which[use], rows[use], cols[use]),
            points=mean,
            covariances=cov,
            roi_of=which[use].astype(np.int64),
            pixel_var=cell**2 / 12 + 0.25,
        )

    def _refine_soft(
        self,
        soft: SoftPoints,
        camera_matrix: np.ndarray,
        cam_from_obj: np.ndarray,
        ok: NDArray[np.bool_],
    ) -> np.ndarray:
        """The RANSAC poses refined on the soft points (pose/refine.py)."""
        k = np.asarray(camera_matrix, np.float64)

        def refine(a: int, b: int) -> np.ndarray:
            """RoIs a..b-1 (each RoI's result does not depend on the others)."""
            part = slice(*np.searchsorted(soft.roi_of, [a, b]))
            out, _ = refine_poses(
                soft.uv[part],
                soft.points[part],
                soft.covariances[part],
                soft.roi_of[part] - a,
                cam_from_obj[a:b],
                ok[a:b],
                k,
                soft.pixel_var[a:b],
                self.soft_refine,
            )
            return out

        n = len(cam_from_obj)
        if self._pool is None or n < 8:
            return refine(0, n)
        # two halves in the decoding threads: numpy lets go of the GIL in its loops
        half = n // 2
        parts = list(self._pool.map(lambda ab: refine(*ab), [(0, half), (half, n)]))
        return np.concatenate(parts)


@dataclass(frozen=True)
class SoftPoints:
    """A frame's soft-decoded cells, RoI by RoI (``roi_of`` sorted)."""

    uv: np.ndarray  # (P, 2) OpenCV pixel coordinates
    points: np.ndarray  # (P, 3) object frame, float32
    covariances: np.ndarray  # (P, 3, 3)
    roi_of: NDArray[np.int64]  # (P,)
    pixel_var: np.ndarray  # (n,) each RoI's cell variance in the image, pixel^2


def paste_window(prob: np.ndarray, roi: RoI, window: Window) -> NDArray[np.bool_]:
    """An n x n RoI probability map resampled onto the image pixels of ``window`` (the
    RoI's, ``roi.window``): bilinear, threshold 0.5; a (0, 0) array for an empty window."""
    n = prob.shape[0]
    a = roi.side / n  # image px per cell; cell centre c -> image u = x0 + (c + 0.5) a - 0.5
    xa, ya, xb, yb = window
    if xa >= xb or ya >= yb:
        return np.zeros((0, 0), bool)
    m = np.array([[a, 0.0, roi.x0 + 0.5 * a - 0.5 - xa], [0.0, a, roi.y0 + 0.5 * a - 0.5 - ya]])
    resampled = cv2.warpAffine(
        prob.astype(np.float32),
        m,
        (xb - xa, yb - ya),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return np.asarray(resampled > 0.5)


def paste_mask(prob: np.ndarray, roi: RoI, width: int, height: int) -> NDArray[np.bool_]:
    """:func:`paste_window` as a full width x height mask (False outside the RoI)."""
    return RoiMasks(
        (width, height),
        (roi.window(width, height),),
        (paste_window(prob, roi, roi.window(width, height)),),
    ).full(0)
