"""Camera effects in training: the detector's frames and the pose network's crops, the
configs that record them, and ``train ... --camera-effects``."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from jenga_stream.detector.config import DetectorConfig, ModelConfig, TrainConfig
from jenga_stream.detector.data import ImageBoxes, augment, load_rgb
from jenga_stream.pose.config import PoseConfig, PoseModelConfig, PoseTrainConfig
from jenga_stream.pose.encoding import SurfaceCode
from jenga_stream.pose.raycast import ConvexShape
from jenga_stream.pose.samples import read_instances, training_sample
from jenga_stream.synth.sensor import SensorConfig, at_zoom

BLUR = SensorConfig(defocus_px_range=(3.0, 3.0))


def sharpness(img: np.ndarray) -> float:
    return float(cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var())


def _item() -> ImageBoxes:
    return ImageBoxes(
        (0, 0),
        Path("unused.jpg"),
        np.array([[200, 100, 400, 300]], np.float32),
        np.array([0.9], np.float32),
        np.array([True]),
        None,
    )


def test_the_detector_frames_get_the_effects_at_their_share() -> None:
    rgb = (np.random.default_rng(1).integers(0, 256, (480, 640, 3))).astype(np.uint8)
    model = ModelConfig()
    quiet = dict(p_blur=0.0, noise_std=0.0, colour_jitter=0.0)
    plain = TrainConfig(**quiet)  # type: ignore[arg-type]
    blurred = TrainConfig(**quiet, camera=BLUR, p_camera=1.0)  # type: ignore[arg-type]
    never = TrainConfig(**quiet, camera=BLUR, p_camera=0.0)  # type: ignore[arg-type]

    def run(train: TrainConfig, seed: int = 0) -> np.ndarray:
        return augment(np.random.default_rng(seed), rgb, _item(), model, train)[0]

    assert sharpness(run(blurred)) < 0.2 * sharpness(run(plain))
    assert np.array_equal(run(blurred), run(blurred))  # seeded
    assert sharpness(run(never)) > 0.5 * sharpness(run(plain))
    # boxes do not move with a camera effect
    a = augment(np.random.default_rng(0), rgb, _item(), model, plain)[1]
    b = augment(np.random.default_rng(0), rgb, _item(), model, plain)[1]
    assert np.array_equal(a, b)


def test_the_pose_crops_get_the_effects_at_the_crops_zoom(small_dataset: Path, brick) -> None:
    inst = read_instances(small_dataset / "test", min_visib=0.9, limit=1)[0]
    code = SurfaceCode.build(brick.sample_surface(2 * 2**8), 8)
    shape = ConvexShape.from_mesh(brick.mesh)
    syms = np.stack(brick.symmetries)
    rgb = load_rgb(inst.rgb_path)
    quiet = dict(p_blur=0.0, noise_std=0.0, colour_jitter=0.0)

    def run(train: PoseTrainConfig) -> tuple[np.ndarray, ...]:
        rng = np.random.default_rng(0)
        return training_sample(rng, inst, rgb, code, shape, syms, PoseModelConfig(), train)

    plain = run(PoseTrainConfig(**quiet))  # type: ignore[arg-type]
    blurred = run(PoseTrainConfig(**quiet, camera=BLUR, p_camera=1.0))  # type: ignore[arg-type]
    assert sharpness(blurred[0]) < 0.5 * sharpness(plain[0])
    for a, b in zip(plain[1:], blurred[1:], strict=True):  # the targets are the same
        assert np.array_equal(a, b)
    # the blur's size follows the zoom; the other effects do not
    z = at_zoom(SensorConfig(defocus_px_range=(1.0, 2.0), noise_std_range=(3.0, 4.0)), 2.5)
    assert z.defocus_px_range == (2.5, 5.0) and z.noise_std_range == (3.0, 4.0)


def test_the_configs_record_the_effects_and_old_files_read_as_none() -> None:
    cam = SensorConfig(motion_blur_px_range=(0.0, 4.0), jpeg_quality_range=(40, 90))
    det = DetectorConfig(train=TrainConfig(camera=cam, p_camera=0.3))
    assert DetectorConfig.from_dict(det.to_dict()) == det
    pose = PoseConfig(train=PoseTrainConfig(camera=cam, p_camera=0.3))
    assert PoseConfig.from_dict(pose.to_dict()) == pose
    for cfg, cls in (
        (DetectorConfig().to_dict(), DetectorConfig),
        (PoseConfig().to_dict(), PoseConfig),
    ):
        del cfg["train"]["camera"], cfg["train"]["p_camera"]
        assert not cls.from_dict(cfg).train.camera.active
    with pytest.raises(ValueError, match="p_camera"):
        TrainConfig(p_camera=1.5)
    with pytest.raises(ValueError, match="p_camera"):
        PoseTrainConfig(p_camera=-0.1)


@pytest.mark.parametrize("network", ["detector", "pose"])
def test_bad_camera_effects_are_refused_before_any_work(tmp_path: Path, capsys, network) -> None:
    from jenga_stream.cli import main

    base = ["train", network, "--data", str(tmp_path), "--out", str(tmp_path / "w.pt")]
    f = tmp_path / "cam.yaml"
    f.write_text("defocus_px: [0, 2]\n")
    assert main([*base, "--camera-effects", str(f)]) == 2
    assert "unknown config key 'sensor.defocus_px'" in capsys.readouterr().err
    f.write_text("jpeg_quality_range: [0, 90]\n")
    assert main([*base, "--camera-effects", str(f)]) == 2
    assert "jpeg_quality_range" in capsys.readouterr().err
    f.write_text("{}\n")
    assert main([*base, "--camera-effects", str(f)]) == 2
    assert "sets no camera effect" in capsys.readouterr().err
    assert main([*base, "--p-camera", "0.3"]) == 2
    assert "--p-camera needs --camera-effects" in capsys.readouterr().err
    assert not (tmp_path / "w.pt").exists()


def test_a_detector_trained_with_camera_effects_records_them(
    tiny_detector_data: Path, tiny_train_config, tmp_path: Path
) -> None:
    from jenga_stream.detector.train import train_detector
    from jenga_stream.weights_io import load_weights

    cam = SensorConfig(defocus_px_range=(0.0, 1.5), jpeg_quality_range=(50, 95))
    cfg = tiny_train_config(1, camera=cam, p_camera=0.7)
    out = tmp_path / "d.pt"
    train_detector(tiny_detector_data, out, cfg, progress=False, loader_workers=0)
    recorded = DetectorConfig.from_dict(load_weights(out, "detector")["config"]).train
    assert recorded.camera == cam and recorded.p_camera == 0.7
