"""The camera effects: off is the rendered image itself; each effect does what it says;
seeded, so a split reproduces."""

import numpy as np

from jenga_stream.synth.sensor import SensorConfig, degrade


def scene_like(seed: int = 0) -> np.ndarray:
    """A textured image with sharp edges (blocks on a gradient)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:96, 0:128]
    img = np.stack([40 + xx, 60 + yy, 90 + (xx + yy) // 2], axis=-1).astype(np.float64)
    for _ in range(12):
        x, y = rng.integers(0, 110), rng.integers(0, 80)
        img[y : y + 16, x : x + 16] = rng.integers(0, 255, 3)
    return img.clip(0, 255).astype(np.uint8)


def sharpness(img: np.ndarray) -> float:
    """Edge energy: the mean second difference (zero on the smooth gradient)."""
    g = img.astype(np.float64).mean(axis=2)
    return float(np.abs(np.diff(g, 2, axis=1)).mean() + np.abs(np.diff(g, 2, axis=0)).mean())


def test_off_is_the_image_itself_and_settings_are_seeded() -> None:
    img = scene_like()
    assert degrade(img, SensorConfig(), np.random.default_rng(0)) is img
    cfg = SensorConfig(
        noise_std_range=(2, 6), exposure_range=(0.7, 1.3), jpeg_quality_range=(40, 80)
    )
    a = degrade(img, cfg, np.random.default_rng(3))
    b = degrade(img, cfg, np.random.default_rng(3))
    c = degrade(img, cfg, np.random.default_rng(4))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_each_effect_moves_the_image_its_way() -> None:
    img = scene_like()
    rng = np.random.default_rng
    brighter = degrade(img, SensorConfig(exposure_range=(1.6, 1.6)), rng(0))
    assert brighter.mean() > img.mean() + 10
    darker = degrade(img, SensorConfig(exposure_range=(0.5, 0.5)), rng(0))
    assert darker.mean() < img.mean() - 10
    tinted = degrade(img, SensorConfig(white_balance_range=(0.3, 0.3)), rng(0)).astype(float)
    ratio = tinted[..., 0].mean() / tinted[..., 2].mean()
    assert abs(np.log(ratio) - np.log(img[..., 0].mean() / img[..., 2].mean())) > 0.2
    assert np.abs(tinted[..., 1] - img[..., 1]).max() <= 1  # green is the reference
    for cfg in (SensorConfig(defocus_px_range=(2, 2)), SensorConfig(motion_blur_px_range=(9, 9))):
        assert sharpness(degrade(img, cfg, rng(0))) < 0.7 * sharpness(img)
    noisy = degrade(img, SensorConfig(noise_std_range=(8, 8)), rng(0)).astype(float)
    residual = noisy - img
    assert 5 < residual.std() < 14 and abs(residual.mean()) < 1
    coded = degrade(img, SensorConfig(jpeg_quality_range=(20, 20)), rng(0))
    assert 0 < np.abs(coded.astype(int) - img).mean() < 12
