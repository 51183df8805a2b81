"""Detector hyper-parameters: one frozen tree, saved beside every checkpoint."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from jenga_stream.synth.sensor import SensorConfig
from jenga_stream.weights_io import tuples


@dataclass(frozen=True)
class ModelConfig:
    input_width: int = 512  # the network sees the frame resized to this (aspect kept 4:3)
    input_height: int = 384
    stride: int = 4  # output heatmap stride w.r.t. the network input
    widths: tuple[int, ...] = (16, 32, 64, 96, 128)  # stem (s2), s4, s8, s16, s32
    blocks: tuple[int, ...] = (1, 2, 2, 2)  # residual blocks at s4 .. s32
    neck: int = 48
    head: int = 48


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    batch_size: int = 16
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 200
    min_visib: float = 0.1  # GT boxes below this visible fraction are ignore regions
    # training crops: the frame is scaled as for inference (x a random factor) and a
    # crop_width x crop_height window of it is cut; smaller than the inference input so a
    # step costs less while the bricks keep the scale the network sees at run time
    crop_width: int = 384
    crop_height: int = 288
    scale_range: tuple[float, float] = (0.7, 1.35)
    p_flip: float = 0.5
    p_blur: float = 0.3
    noise_std: float = 6.0  # uint8 units, upper bound of a random per-image level
    colour_jitter: float = 0.3
    wh_weight: float = 0.1
    offset_weight: float = 1.0
    # 1 - GIoU of the decoded box (detector/losses.py), on top of the L1 terms: weighs a
    # box's error at its own scale (0: the L1 terms alone)
    giou_weight: float = 5.0
    # > 0: validate and ship the moving average of the weights with this decay
    # (detector/ema.py); 0: the raw weights of the epoch. Off: the shipped recipe with
    # 0.999 scores val AP 0.765 / AP50 0.946 against 0.766 / 0.951 without (docs/detector.md)
    ema_decay: float = 0.0
    bf16: bool = True
    seed: int = 0
    checkpoint_every: int = 1  # epochs
    val_images: int = 200  # val images scored after each epoch (AP50 for model selection)
    # where a brick's peak is trained: "centre" of its visible box (CenterNet), or
    # "visible": the centre if it is on the brick's visible mask, else the nearest visible
    # pixel (detector/anchors.py)
    anchor: Literal["centre", "visible"] = "visible"
    # camera effects (synth/sensor.py) on a share p_camera of the training frames, before
    # the crop; off (every range neutral) in the shipped recipe
    camera: SensorConfig = field(default_factory=SensorConfig)
    p_camera: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.p_camera <= 1.0:
            raise ValueError(f"p_camera must be in [0, 1], not {self.p_camera}")
        if self.anchor not in ("centre", "visible"):
            raise ValueError(f"anchor must be 'centre' or 'visible', not {self.anchor!r}")
        if self.giou_weight < 0:
            raise ValueError(f"giou_weight must be >= 0, not {self.giou_weight}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), not {self.ema_decay}")


@dataclass(frozen=True)
class InferenceConfig:
    """How frames are fed to the trained network. Chosen on val after training (the
    trained 512x384 network reads val AP50 0.9545 at 576x448 against 0.9510;
    docs/detector.md), so a resumed training does not compare it."""

    # the size the frame is resized to; None: the model's training input size
    width: int | None = None
    height: int | None = None
    # how: "linear", as the training crops are scaled (cv2.warpAffine), or "area": val AP50
    # 0.9546 against 0.9545, and 0.3 ms against 2.4 ms a frame (docs/detector.md)
    resize: Literal["linear", "area"] = "linear"

    def __post_init__(self) -> None:
        if self.resize not in ("linear", "area"):
            raise ValueError(f"resize must be 'linear' or 'area', not {self.resize!r}")
        if (self.width is None) != (self.height is None):
            raise ValueError("the inference size needs both a width and a height, or neither")
        for v in (self.width, self.height):
            if v is not None and (v <= 0 or v % 32):
                raise ValueError(f"inference sizes must be positive multiples of 32, not {v}")

    @staticmethod
    def parse(text: str) -> InferenceConfig:
        """``"576x448"`` -> InferenceConfig(576, 448); ValueError on anything else."""
        parts = text.lower().split("x")
        if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
            raise ValueError(f"want WxH, e.g. 576x448, not {text!r}")
        return InferenceConfig(int(parts[0]), int(parts[1]))


@dataclass(frozen=True)
class DetectorConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    infer: InferenceConfig = field(default_factory=InferenceConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def input_size(self) -> tuple[int, int]:
        """(width, height) a frame is resized to at run time."""
        if self.infer.width is None or self.infer.height is None:
            return self.model.input_width, self.model.input_height
        return self.infer.width, self.infer.height

    def trained_part(self) -> tuple[ModelConfig, TrainConfig]:
        """What a checkpoint must share with a run that resumes it."""
        return self.model, self.train

    @staticmethod
    def from_dict(d: dict[str, Any]) -> DetectorConfig:
        # older weights predate these keys: they were trained the old way
        train = {"anchor": "centre", "giou_weight": 0.0, "ema_decay": 0.0, **tuples(d["train"])}
        train["camera"] = SensorConfig(**tuples(train.get("camera") or {}))
        return DetectorConfig(
            ModelConfig(**tuples(d["model"])),
            TrainConfig(**train),
            InferenceConfig(**{"resize": "area", **d.get("infer", {})}),
        )
