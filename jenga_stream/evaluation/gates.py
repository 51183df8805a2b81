"""The pose gate: which pose hypotheses the ablation rows choose from.

``inertial_only``, ``vision_only``, the oracle selection and the ``*_accepted`` rows choose
among the poses a :class:`PoseGate` passes: at least ``min_inliers`` PnP inliers, at most
``max_contradicted`` of the silhouette on a farther brick's mask and at most
``max_unexplained`` of the mask outside the silhouette (1: no such check). The paper's own
rows (all poses, random, confidence) choose among every detection, and ``ours`` applies
its own config's rules, so neither depends on the gate.

The default gate is the default selection's pose rules (chosen with it on the default
val split). A preset can carry its own gate (:data:`NAMED`), chosen on its val split for
inertial only, the ablation with no parameter of its own (``bench/baseline_gate.py``: the
best val mAP of a grid of gates whose coverage has a 95% Wilson lower bound >= 0.95,
taken only where its paired interval against the default gate is clear of 0;
docs/benchmark.md, "The ablation's pose gate"). A report takes the gate of the preset its
split was generated with (:func:`resolve_gate`), whatever selection ``ours`` runs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jenga_stream.config_file import ConfigError, apply_fields, load_mapping, named_or_file
from jenga_stream.dataset.reader import GENERATION_RECORD, generation_record
from jenga_stream.selection.select import SelectionConfig


@dataclass(frozen=True)
class PoseGate:
    """Which pose hypotheses the ablation rows choose from; the defaults are the default
    selection's pose rules."""

    min_inliers: int = SelectionConfig.min_inliers
    max_contradicted: float = SelectionConfig.max_contradicted
    max_unexplained: float = SelectionConfig.max_unexplained

    def __post_init__(self) -> None:
        if self.min_inliers < 0:
            raise ValueError(f"min_inliers must be >= 0, got {self.min_inliers}")
        for name in ("max_contradicted", "max_unexplained"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")

    @classmethod
    def of(cls, cfg: SelectionConfig) -> PoseGate:
        """A selection's own pose rules as a gate."""
        return cls(cfg.min_inliers, cfg.max_contradicted, cfg.max_unexplained)

    def describe(self) -> str:
        return (
            f"n_inliers >= {self.min_inliers}, contradicted_px / amodal_px <= "
            f"{self.max_contradicted}, unexplained_px / visible_px <= {self.max_unexplained} "
            "(1: off; a rule whose columns the file lacks is not applied)"
        )


#: Each preset's gate, by the preset's name (``generate --preset``).
NAMED: dict[str, PoseGate] = {
    # the tool's choice on `data/bricks` val (350 inliers, 0.03 contradicted) reads +0.023
    # (+0.008..+0.039) there but does not carry to the test splits (pooled -0.001; s4
    # -0.024, clear of 0), so the default gate is the selection's rules (docs/benchmark.md)
    "default": PoseGate(),
    # `bench/baseline_gate.py data/paper:val:P.csv` (500 images, OpenVINO int8 on AVX-512
    # BF16): inertial only 0.660 at coverage 0.984 against 0.588 with the default gate,
    # paired +0.072 (+0.041..+0.106); on the preset's two test splits +0.054 and +0.031,
    # each clear of 0 (docs/benchmark.md)
    "paper": PoseGate(min_inliers=300, max_contradicted=0.03, max_unexplained=0.03),
}


def load_gate(spec: str | Path) -> PoseGate:
    """A name of :data:`NAMED`, or a YAML / JSON file of :class:`PoseGate` fields (a field
    left out takes the default gate's value); ConfigError naming what is wrong."""
    path = named_or_file(spec, NAMED, "pose gate")
    return NAMED[str(spec)] if path is None else gate_from(load_mapping(path), str(path))


def gate_from(fields: Mapping[str, Any], where: str = "the pose gate") -> PoseGate:
    try:
        gate: PoseGate = apply_fields(PoseGate(), fields)
    except ValueError as exc:  # a ConfigError, or one of PoseGate's own rules
        raise ConfigError(f"{where}: {exc}") from None
    return gate


#: what a generated split records its preset in
SPLIT_RECORD = GENERATION_RECORD


def split_preset(split_dir: Path) -> str | None:
    """The generator preset a split records; None when it records none (not generated
    here). ConfigError when the record is there but unreadable."""
    try:
        record = generation_record(split_dir)
    except ValueError as exc:
        raise ConfigError(f"{exc}; give --pose-gate") from None
    preset = record.get("preset") if isinstance(record, dict) else None
    return preset if isinstance(preset, str) else None


def resolve_gate(spec: str | Path | None, split_dir: Path) -> tuple[PoseGate, str]:
    """The gate a report uses, and where it comes from: ``spec`` (a name or file) when
    given, else the gate of the preset the split was generated with (the default gate
    for a preset without one, or a split that records none)."""
    if spec is not None:
        return load_gate(spec), f"--pose-gate {spec}"
    preset = split_preset(split_dir)
    if preset in NAMED:
        return NAMED[preset], f"the split's preset {preset!r}"
    return NAMED["default"], "default" + ("" if preset else " (the split records no preset)")
