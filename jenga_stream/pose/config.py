"""Pose network hyper-parameters: one frozen tree, saved with the weights."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from jenga_stream.synth.sensor import SensorConfig
from jenga_stream.weights_io import tuples


@dataclass(frozen=True)
class PoseModelConfig:
    input_size: int = 128  # square RoI crop fed to the network
    output_size: int = 64  # code / mask map (half resolution, as ZebraPose)
    bits: int = (
        17  # code length: decoding bias < 0.1 deg at 64 x 64 (d = 16: 0.13 deg, d = 10: 1.2 deg)
    )
    widths: tuple[int, ...] = (16, 32, 64, 96, 128)  # encoder at strides 2, 4, 8, 16, 32
    samples_per_code: int = 2  # surface samples per leaf group when building the code
    # a last output channel, the amodal mask (the whole brick in the RoI, hidden parts
    # included), with the codes trained on all of it (Pix2Pose-style): PnP then gets
    # correspondences across a partly hidden brick, not only on its visible patch
    amodal: bool = False

    @property
    def channels(self) -> int:
        """Output channels: visible mask, ``bits`` code bits, then the amodal mask."""
        return 1 + self.bits + int(self.amodal)


@dataclass(frozen=True)
class PoseTrainConfig:
    # 14 x 24K crops ~ 90 min on 2 cores (~64 crops/s); each epoch draws a fresh random
    # subset of the train instances, so a short schedule still sees every scene
    epochs: int = 14
    samples_per_epoch: int = 24000
    batch_size: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 300
    min_visib: float = 0.1  # instances seen less than this are not trained on
    # dynamic zoom-in: RoI side = pad x box side, centre shifted by up to shift x side
    pad_range: tuple[float, float] = (1.1, 1.5)
    shift: float = 0.1
    colour_jitter: float = 0.3
    p_blur: float = 0.3
    noise_std: float = 6.0
    hier_sigma: float = 0.5  # ZebraPose hierarchical bit weights: exp(sigma * min(e, 0.5 - e))
    mask_weight: float = 1.0
    # amodal nets: weight of the code loss on cells where the brick is hidden (visible
    # cells weigh 1); the amodal mask's loss weighs ``mask_weight``
    hidden_code_weight: float = 0.5
    bf16: bool = True
    seed: int = 0
    val_instances: int = 400
    # camera effects (synth/sensor.py) on a share p_camera of the training crops, their
    # blurs scaled to the crop's zoom; off (every range neutral) in the shipped recipe
    camera: SensorConfig = field(default_factory=SensorConfig)
    p_camera: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.p_camera <= 1.0:
            raise ValueError(f"p_camera must be in [0, 1], not {self.p_camera}")


@dataclass(frozen=True)
class PoseConfig:
    model: PoseModelConfig = field(default_factory=PoseModelConfig)
    train: PoseTrainConfig = field(default_factory=PoseTrainConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> PoseConfig:
        """Older files lack keys added since: those take their defaults (``amodal`` off)."""
        try:
            train = tuples(d["train"])
            train["camera"] = SensorConfig(**tuples(train.get("camera") or {}))
            return PoseConfig(PoseModelConfig(**tuples(d["model"])), PoseTrainConfig(**train))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a pose network config ({exc})") from None
