"""Generate a split of the benchmark: scenes -> renders -> ground truth -> BOP + COCO files.

Determinism: scene k of a split is drawn from ``(seed, split, k)`` only, so the
same command writes the same annotation bytes whatever the shard or worker
count. ``--shard i/N`` takes scenes k with ``k % N == i``. A scene directory
is complete once its ``scene_gt_info.json`` exists; re-running skips complete
scenes, so an interrupted job resumes where it stopped.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from jenga_stream import __version__
from jenga_stream.dataset.bop import BopSceneWriter, dump_json, write_models
from jenga_stream.dataset.coco import CocoSceneWriter
from jenga_stream.dataset.groundtruth import image_gt, scene_graspable
from jenga_stream.dataset.reader import GENERATION_RECORD
from jenga_stream.objects import ObjectModel, cuboid_model, model_from_source
from jenga_stream.render.renderer import RenderedView
from jenga_stream.scene import SceneSpec, ViewSpec, as_matrix, spec_to_json
from jenga_stream.synth.config import GeneratorConfig
from jenga_stream.synth.sampler import SPLIT_CODES, sample_scene
from jenga_stream.synth.sensor import SensorConfig, degrade

CONFIG_FILE = GENERATION_RECORD
SENSOR_STREAM = 7  # the sensor effects' own random stream of a scene's seed


@dataclass(frozen=True)
class GenerateJob:
    out: Path
    split: str
    images: int
    seed: int
    shard: tuple[int, int] = (0, 1)
    workers: int = 1
    config: GeneratorConfig = field(default_factory=GeneratorConfig)
    object_source: dict[str, Any] = field(default_factory=lambda: dict(cuboid_model().source))
    #: how ``config`` was described: a preset's name and the overrides given on top of it
    #: (synth/presets.py, synth/overrides.py); recorded with the split
    preset: str = "default"
    overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.split not in SPLIT_CODES:
            raise ValueError(f"unknown split {self.split!r}; choose from {sorted(SPLIT_CODES)}")
        if self.images < 1:
            raise ValueError(f"--images must be at least 1 (got {self.images})")
        i, n = self.shard
        if not (n >= 1 and 0 <= i < n):
            raise ValueError(f"--shard must be i/N with 0 <= i < N (got {i}/{n})")
        if self.workers < 1:
            raise ValueError(f"--workers must be at least 1 (got {self.workers})")

    def plan(self) -> list[tuple[int, int]]:
        """(scene_index, n_views) of this shard's scenes."""
        per = self.config.camera.views_per_scene
        n_scenes = -(-self.images // per)
        scenes = [(k, min(per, self.images - k * per)) for k in range(n_scenes)]
        i, n = self.shard
        return [s for s in scenes if s[0] % n == i]

    def record(self) -> dict[str, Any]:
        """What the split was generated with (identical for every shard)."""
        return {
            "jenga_stream_version": __version__,
            "split": self.split,
            "seed": self.seed,
            "images": self.images,
            "object": self.object_source,
            "preset": self.preset,
            "overrides": self.overrides,
            "config": asdict(self.config),
        }


@dataclass(frozen=True)
class GenerateSummary:
    images: int
    scenes: int
    skipped_scenes: int
    seconds: float


def render_scene(
    renderer: Any, model: ObjectModel, job: GenerateJob, scene_index: int, n_views: int
) -> int:
    """Draw scene ``scene_index`` of the job's split and write it."""
    spec = sample_scene(
        model, job.config, seed=job.seed, split=job.split, scene_index=scene_index, n_views=n_views
    )
    return write_scene(renderer, model, spec, job.out / job.split, job.config.sensor)


def write_scene(
    renderer: Any,
    model: ObjectModel,
    spec: SceneSpec,
    split_dir: Path,
    sensor: SensorConfig | None = None,
) -> int:
    """Render a scene description and write its BOP + COCO files under ``split_dir``.

    Used by :func:`render_scene`, and on its own to re-render a saved
    ``scene_spec.json`` (audits, or the same scenes with another renderer setting).
    """
    bop = BopSceneWriter(split_dir, spec.scene_id)
    coco = CocoSceneWriter(bop.dir, model.name)
    (bop.dir / "scene_spec.json").write_text(spec_to_json(spec) + "\n")
    graspable = scene_graspable(spec, model)
    renderer.load(spec, model)

    # ground truth + files of view i in a helper thread while view i + 1 renders
    # (the encoders and most numpy calls release the GIL)

    def finish(view: ViewSpec, rendered: RenderedView) -> None:
        if sensor is not None and sensor.active:  # the camera's effects, seeded per view
            rng = np.random.default_rng([*spec.seed, SENSOR_STREAM, view.im_id])
            rendered = replace(rendered, rgb=degrade(rendered.rgb, sensor, rng))
        gt = image_gt(spec, view, rendered, model, graspable)
        bop.add(gt)
        coco.add(gt)

    pending: deque[Future[None]] = deque()
    with ThreadPoolExecutor(max_workers=1) as pool:
        for view in spec.views:
            rendered = renderer.render(as_matrix(view.world_from_cam))
            pending.append(pool.submit(finish, view, rendered))
            while len(pending) > 1:  # bound memory: at most one view waiting
                pending.popleft().result()
        while pending:
            pending.popleft().result()
    coco.close()
    bop.close()  # last: marks the scene complete
    return len(spec.views)


# --- worker process state (one renderer per process) ---------------------------------
_WORKER: dict[str, Any] = {}


def _worker_init(job: GenerateJob) -> None:
    from jenga_stream.render.renderer import SceneRenderer

    model = model_from_source(job.object_source)
    _WORKER.update(
        job=job,
        model=model,
        renderer=SceneRenderer(job.config.camera.width, job.config.camera.height),
    )


def _worker_scene(task: tuple[int, int]) -> int:
    return render_scene(_WORKER["renderer"], _WORKER["model"], _WORKER["job"], *task)


def _check_output(job: GenerateJob) -> None:
    split_dir = job.out / job.split
    path = split_dir / CONFIG_FILE
    if path.is_file():
        old = _as_recorded_now(json.loads(path.read_text()))
        new = json.loads(json.dumps(job.record()))
        if old != new:
            changed = sorted(k for k in new if old.get(k) != new[k])
            raise FileExistsError(
                f"{split_dir} holds a split generated with different settings "
                f"({', '.join(changed)} differ); choose another --out or delete it"
            )
    split_dir.mkdir(parents=True, exist_ok=True)
    dump_json(path, job.record())


def _as_recorded_now(old: dict[str, Any]) -> dict[str, Any]:
    """A split's record with the fields it predates at their defaults: a split written
    before a config field existed was made with that field's default."""
    from jenga_stream.synth.overrides import merge

    out = {"preset": "default", "overrides": {}, **old}
    out["config"] = merge(json.loads(json.dumps(asdict(GeneratorConfig()))), old.get("config", {}))
    return out


def _pending(job: GenerateJob) -> tuple[list[tuple[int, int]], int]:
    todo, skipped = [], 0
    for scene_index, n_views in job.plan():
        if (job.out / job.split / f"{scene_index:06d}" / "scene_gt_info.json").is_file():
            skipped += 1
        else:
            todo.append((scene_index, n_views))
    return todo, skipped


def _run(job: GenerateJob, todo: list[tuple[int, int]]) -> Iterator[int]:
    if job.workers == 1:
        _worker_init(job)
        try:
            for task in todo:
                yield _worker_scene(task)
        finally:
            _WORKER.pop("renderer").close()
        return
    ctx = mp.get_context("spawn")  # EGL contexts do not survive fork
    with ctx.Pool(job.workers, initializer=_worker_init, initargs=(job,)) as pool:
        yield from pool.imap_unordered(_worker_scene, todo)


def generate(job: GenerateJob, *, progress: bool = True) -> GenerateSummary:
    model = model_from_source(job.object_source)
    _check_output(job)
    write_models(job.out, model)
    todo, skipped = _pending(job)
    total = sum(n for _, n in todo)
    start = time.perf_counter()
    done = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="img", desc=f"generate {job.split}")
    try:
        for n in _run(job, todo):
            done += n
            if bar is not None:
                bar.update(n)
    finally:
        if bar is not None:
            bar.close()
    return GenerateSummary(done, len(todo), skipped, time.perf_counter() - start)
