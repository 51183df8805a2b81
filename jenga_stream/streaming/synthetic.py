"""The live-like source: a rendered flange-camera trajectory around a generated stack.

Frames come at ``fps`` on a fixed clock from t = 0 with a simulated 200 Hz IMU
(:mod:`.trajectory`), and the ground truth of every brick attached. Paced in
real time (``realtime=True``), the source renders the newest frame that is due
when asked for the next one, and counts the frames it skipped as dropped: a
slow consumer sees fewer frames, never older ones. IMU samples are never
dropped: a frame carries every sample since the previous delivered frame.
Otherwise (``realtime=False``) every frame is rendered, as fast as possible.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from jenga_stream.dataset.groundtruth import image_gt, scene_graspable
from jenga_stream.geometry import invert, transform_points
from jenga_stream.objects import ObjectModel, cuboid_model
from jenga_stream.scene import ImuReading, SceneSpec, ViewSpec, as_matrix, to_tuple
from jenga_stream.streaming.frames import CameraFrame, FrameTruth, ImuSamples
from jenga_stream.streaming.trajectory import ImuNoise, ImuSimulator, Trajectory, TrajectoryConfig
from jenga_stream.synth.config import GeneratorConfig
from jenga_stream.synth.sampler import sample_scene

#: Time stamp of t = 0 (ns): 2026-01-01T00:00:00Z, so logs show a plausible date.
EPOCH_NS = 1_767_225_600_000_000_000


@dataclass(frozen=True)
class LiveConfig:
    fps: float = 15.0
    frames: int | None = None  # None: until stopped
    realtime: bool = True
    seed: int = 0
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    imu: ImuNoise = field(default_factory=ImuNoise)

    def __post_init__(self) -> None:
        if not 0.1 <= self.fps <= 120:
            raise ValueError(f"fps must be within 0.1..120, got {self.fps}")
        if self.frames is not None and self.frames < 1:
            raise ValueError("frames must be at least 1")


class LiveLikeSource:
    """Iterate to get :class:`CameraFrame` s; ``dropped`` counts skipped frames."""

    def __init__(self, cfg: LiveConfig | None = None, model: ObjectModel | None = None) -> None:
        from jenga_stream.render.renderer import SceneRenderer

        self.cfg = cfg or LiveConfig()
        self.model = model or cuboid_model()
        self.spec: SceneSpec = sample_scene(
            self.model,
            GeneratorConfig(),
            seed=self.cfg.seed,
            split="live",
            scene_index=0,
            n_views=0,
        )
        self.graspable = scene_graspable(self.spec, self.model)
        verts = np.concatenate(
            [
                transform_points(as_matrix(b.world_from_obj), self.model.vertices)
                for b in self.spec.bricks
            ]
        )
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] * 0.6])
        azimuth = float(np.random.default_rng(self.cfg.seed).uniform(0, 2 * np.pi))
        self.trajectory = Trajectory(centre, azimuth, self.cfg.trajectory)
        self.cam_from_imu = as_matrix(self.spec.cam_from_imu)
        self.imu = ImuSimulator(self.trajectory, self.cam_from_imu, self.cfg.imu, self.cfg.seed)
        k = self.spec.intrinsics
        self.camera_matrix = k.matrix
        self.renderer = SceneRenderer(k.width, k.height)
        self.renderer.load(self.spec, self.model)
        self.dropped = 0
        self.live = self.cfg.realtime

    def _frame(self, index: int) -> CameraFrame:
        t = index / self.cfg.fps
        world_from_cam = self.trajectory.world_from_cam(t)
        t_ns, acc, gyro = self.imu.until(t)
        rendered = self.renderer.render(world_from_cam)
        view = ViewSpec(
            index, to_tuple(world_from_cam), ImuReading((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        )
        gt = image_gt(self.spec, view, rendered, self.model, self.graspable)
        up_world = np.array([0.0, 0.0, 1.0])
        truth = FrameTruth(
            cam_from_obj=np.stack([i.cam_from_obj for i in gt.instances]),
            graspable=np.array([i.graspable for i in gt.instances], bool),
            visib_fract=np.array([i.visib_fract for i in gt.instances]),
            up_cam=invert(world_from_cam)[:3, :3] @ up_world,
        )
        return CameraFrame(
            index=index,
            t_ns=EPOCH_NS + round(t * 1e9),
            rgb=rendered.rgb,
            camera_matrix=self.camera_matrix.copy(),
            cam_from_imu=self.cam_from_imu.copy(),
            imu=ImuSamples(t_ns + EPOCH_NS, acc, gyro),
            truth=truth,
        )

    def __iter__(self) -> Iterator[CameraFrame]:
        total = self.cfg.frames
        index = 0
        start = time.monotonic()
        while total is None or index < total:
            if self.cfg.realtime:
                due = int(np.floor((time.monotonic() - start) * self.cfg.fps))
                if due > index:  # fell behind: skip to the newest due frame
                    last = due if total is None else min(due, total - 1)
                    self.dropped += last - index
                    index = last
                else:  # early: wait for the frame's time
                    time.sleep(max(0.0, start + index / self.cfg.fps - time.monotonic()))
            yield self._frame(index)
            index += 1

    def take_diagnostics(self) -> list[tuple[int, str, str]]:
        """A rendered source has no damaged input to report."""
        return []

    def close(self) -> None:
        self.renderer.close()
