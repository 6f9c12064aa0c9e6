"""Typed, frozen configuration of the learner: the model, the loss and a training run.

Every field has a docstring: ``agents train --help`` shows them (tyro reads field docstrings).
Configurations are validated at construction (``__post_init__``) and raise ``ValueError`` naming
the field and the allowed values. :class:`TrainConfig` holds a :class:`ModelConfig` and a
:class:`LossConfig`; the loss fields keep their flat flags (``--loss``, ``--truncation``,
``--lambda``) and their flat keys in ``config.json`` (:meth:`TrainConfig.to_dict`).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Annotated, Any, Literal

import tyro

from scenegym.bev import BEV_MAP_LAYERS
from scenegym.presets import PRESETS, get_preset
from scenegym.scene import CLASS_GROUPS

__all__ = [
    "ARCHITECTURE_FIELDS",
    "FIRST_STAGE_FIELDS",
    "DEFAULT_LAMBDA",
    "DEVICES",
    "LOSS_KINDS",
    "TRUNCATIONS",
    "Device",
    "LossConfig",
    "LossKind",
    "ModelConfig",
    "TrainConfig",
    "Truncation",
    "default_map_channels",
    "is_resumable",
    "resume_mismatch",
    "truncation_value",
]

LossKind = Literal["vanilla", "offroad", "ellipse", "point_dtr"]
"""Scene-compliance terms added to the vanilla trajectory loss (``vanilla`` adds none)."""
LOSS_KINDS: tuple[str, ...] = typing.get_args(LossKind)

Truncation = Literal["0.5", "1", "2", "none"]
"""Truncation of the ellipse loss at this Mahalanobis distance; ``none`` means no truncation."""
TRUNCATIONS: tuple[str, ...] = typing.get_args(Truncation)

Device = Literal["cpu", "cuda"]
"""Devices a run can train on."""
DEVICES: tuple[str, ...] = typing.get_args(Device)

OutputStride = Literal[2, 4]
_OUTPUT_STRIDES: tuple[int, ...] = typing.get_args(OutputStride)

#: Default lambda (weight of the scene-compliance term) per loss kind. For ``offroad`` it is the
#: upweight factor of the x, y terms of off-road false-positive waypoints (Niedoba et al.: 5).
#: For the ellipse loss the paper's 0.03 at 0.16 m cells corresponds to about 1.17 with
#: mass-normalised rasters (DESIGN.md section 6).
DEFAULT_LAMBDA: dict[str, float] = {
    "vanilla": 0.0,
    "offroad": 5.0,
    "ellipse": 1.17,
    "point_dtr": 1.0,
}

_RESUMABLE = "resumable"
"""Field-metadata key: the field may differ between a checkpoint and the ``--resume`` run."""


def truncation_value(name: str) -> float | None:
    """``"0.5" | "1" | "2" | "none"`` -> the Mahalanobis radius, or None for no truncation."""
    if name not in TRUNCATIONS:
        raise ValueError(f"truncation must be one of {list(TRUNCATIONS)}, got {name!r}")
    return None if name == "none" else float(name)


def default_map_channels() -> int:
    """``M``: the number of BEV map layers, ``len(scenegym.bev.BEV_MAP_LAYERS)``."""
    return len(BEV_MAP_LAYERS)


def _positive(cls: str, name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{cls}.{name} must be a positive number, got {value!r}")


def _resumable(default: Any) -> Any:
    """A field that may differ on ``--resume`` (how long, where and how verbosely to run)."""
    return dataclasses.field(default=default, metadata={_RESUMABLE: True})


def is_resumable(field: dataclasses.Field) -> bool:
    """Whether ``field`` may differ between a checkpoint's config and the resuming run's."""
    return bool(field.metadata.get(_RESUMABLE, False))


def resume_mismatch(saved: Any, current: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields, not marked resumable, in which two configs differ
    (nested configs are compared field by field)."""
    out = []
    for f in dataclasses.fields(saved):
        if is_resumable(f):
            continue
        a, b = getattr(saved, f.name), getattr(current, f.name)
        if dataclasses.is_dataclass(a) and type(a) is type(b):
            out += resume_mismatch(a, b, f"{prefix}{f.name}.")
        elif a != b:
            out.append(prefix + f.name)
    return out


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """The MultiXNet-style network: BEV backbone, detection head, second-stage trajectory head."""

    preset: str = "cpu"
    """BEV preset (the grid, T_h, T_f): one of 'cpu', 'paper'."""
    classes: tuple[str, ...] = CLASS_GROUPS
    """Detected classes, each with its own objectness and box head (names from
    scenegym.scene.CLASS_GROUPS: vehicle, pedestrian, cyclist); actors of other classes are
    background."""
    lidar_channels: int = 0
    """LiDAR input channels V*T_h; 0 means from the preset."""
    map_channels: int = 0
    """Map raster channels M; 0 means len(scenegym.bev.BEV_MAP_LAYERS)."""
    widths: tuple[int, ...] = (24, 48, 64)
    """Channels of the backbone stages at strides 2, 4, 8 (the stem is stride 2)."""
    blocks: tuple[int, ...] = (1, 1, 1)
    """Residual blocks per backbone stage."""
    fpn_channels: int = 48
    """Channels of the feature-pyramid output."""
    output_stride: OutputStride = 4
    """Stride of the detection feature map relative to the BEV grid."""
    roi_samples: tuple[int, int] = (10, 8)
    """Rotated RoI samples (along the heading, across it)."""
    roi_front: float = 24.0
    """RoI extent ahead of the actor centre [m]."""
    roi_back: float = 8.0
    """RoI extent behind the actor centre [m]."""
    roi_half_width: float = 10.0
    """RoI half width [m]."""
    traj_hidden: int = 256
    """Hidden units of the trajectory MLP."""
    traj_scale: float = 10.0
    """Output scale of the trajectory head [m per unit]: keeps raw outputs near 1."""
    focal_alpha: float = 0.25
    """Focal loss alpha (positive-class weight)."""
    focal_gamma: float = 2.0
    """Focal loss gamma."""
    prior_prob: float = 0.01
    """Initial objectness probability (bias of the objectness logit)."""
    box_weight: float = 1.0
    """Weight of the first-stage box regression loss."""
    score_threshold: float = 0.02
    """Minimum detection score kept at inference."""
    pre_nms_top_k: int = 300
    """Cells kept (by score) before rotated NMS."""
    nms_iou: float = 0.2
    """Rotated-IoU threshold of NMS."""
    max_detections: int = 64
    """Detections kept per sample after NMS."""
    roi_jitter_xy: float = 0.2
    """Std of the jitter [m] added to ground-truth RoIs during training."""
    roi_jitter_theta: float = 0.03
    """Std of the heading jitter [rad] of ground-truth RoIs during training."""
    first_stage_motion: bool = True
    """MultiXNet's first-stage trajectory: every cell also regresses its actor's future, which
    the second stage reads at the RoI centre and refines (False: the second stage alone)."""
    motion_weight: float = 1.0
    """Weight of the first-stage trajectory loss."""
    history_roi: bool = False
    """The second stage also reads the actor's own LiDAR history at the grid's resolution: each
    sweep's occupancy (any height) sampled in a rotated window around the RoI (history_front /
    history_back / history_half_width at history_samples), so it sees how far the points moved
    between sweeps (the FPN features at the output stride blur that)."""
    history_samples: tuple[int, int] = (32, 12)
    """Samples of the history window along and across the heading."""
    history_front: float = 4.0
    """History window extent ahead of the actor centre [m]."""
    history_back: float = 9.0
    """History window extent behind the actor centre [m] (where its past sweeps are)."""
    history_half_width: float = 2.4
    """History window half width [m]."""
    history_skip_bins: int = 0
    """Height bins left out at the bottom of each sweep before its occupancy is taken for the
    history window (0: any height; 1: not the lowest bin, below z_min + z_cell = 0.2 m above
    the map's terrain on both presets (``Preset.heights``), where the ground's returns are,
    slopes included: the actor's own points stay)."""
    history_correlation: bool = False
    """The history encoder also reads, for every past sweep, its correlation with the current
    sweep moved back along the heading by each shift (2 m of reversing to the window's back
    edge) and the travel at the correlation's soft maximum: the actor's speed, read directly
    (agents.model.history.shift_correlation; requires history_roi)."""
    roi_detections: float = 0.5
    """Share of second-stage training RoIs taken from the model's own matched detections (the
    paper trains on detections); the rest are jittered ground-truth boxes."""

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(
                f"ModelConfig.preset must be one of {sorted(PRESETS)}, got {self.preset!r}"
            )
        object.__setattr__(self, "classes", tuple(str(c) for c in self.classes))
        if (
            not self.classes
            or len(set(self.classes)) != len(self.classes)
            or not set(self.classes) <= set(CLASS_GROUPS)
        ):
            raise ValueError(
                f"ModelConfig.classes must be distinct names from {list(CLASS_GROUPS)}, "
                f"got {list(self.classes)}"
            )
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
        object.__setattr__(self, "blocks", tuple(int(b) for b in self.blocks))
        object.__setattr__(self, "roi_samples", tuple(int(r) for r in self.roi_samples))
        object.__setattr__(self, "history_samples", tuple(int(r) for r in self.history_samples))
        if len(self.history_samples) != 2 or min(self.history_samples) < 4:
            raise ValueError(
                f"ModelConfig.history_samples must be 2 ints >= 4, got {self.history_samples}"
            )
        for name in ("history_front", "history_back", "history_half_width"):
            _positive("ModelConfig", name, getattr(self, name))
        if self.history_skip_bins < 0:
            raise ValueError(
                f"ModelConfig.history_skip_bins must be >= 0, got {self.history_skip_bins}"
            )
        if len(self.widths) != 3 or min(self.widths) < 1:
            raise ValueError(f"ModelConfig.widths must be 3 positive ints, got {self.widths}")
        if len(self.blocks) != 3 or min(self.blocks) < 0:
            raise ValueError(f"ModelConfig.blocks must be 3 non-negative ints, got {self.blocks}")
        if self.output_stride not in _OUTPUT_STRIDES:
            raise ValueError(
                f"ModelConfig.output_stride must be one of {list(_OUTPUT_STRIDES)}, "
                f"got {self.output_stride}"
            )
        if len(self.roi_samples) != 2 or min(self.roi_samples) < 2:
            raise ValueError(f"ModelConfig.roi_samples must be 2 ints >= 2, got {self.roi_samples}")
        for name in ("fpn_channels", "traj_hidden", "pre_nms_top_k", "max_detections"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ModelConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("roi_front", "roi_half_width", "traj_scale", "focal_gamma", "box_weight"):
            _positive("ModelConfig", name, getattr(self, name))
        if self.roi_back < 0 or self.roi_back + self.roi_front <= 0:
            raise ValueError(f"ModelConfig.roi_back must be >= 0, got {self.roi_back}")
        if not 0 < self.prior_prob < 1:
            raise ValueError(f"ModelConfig.prior_prob must be in (0, 1), got {self.prior_prob}")
        if not 0 <= self.focal_alpha <= 1:
            raise ValueError(f"ModelConfig.focal_alpha must be in [0, 1], got {self.focal_alpha}")
        if not 0 <= self.score_threshold < 1:
            raise ValueError(
                f"ModelConfig.score_threshold must be in [0, 1), got {self.score_threshold}"
            )
        if not 0 < self.nms_iou <= 1:
            raise ValueError(f"ModelConfig.nms_iou must be in (0, 1], got {self.nms_iou}")
        if self.motion_weight < 0:
            raise ValueError(f"ModelConfig.motion_weight must be >= 0, got {self.motion_weight}")
        if not 0 <= self.roi_detections <= 1:
            raise ValueError(
                f"ModelConfig.roi_detections must be in [0, 1], got {self.roi_detections}"
            )
        if self.roi_jitter_xy < 0 or self.roi_jitter_theta < 0:
            raise ValueError("ModelConfig.roi_jitter_xy and roi_jitter_theta must be >= 0")
        p = get_preset(self.preset)
        if self.lidar_channels == 0:
            object.__setattr__(self, "lidar_channels", p.n_z * p.t_history)
        if self.map_channels == 0:
            object.__setattr__(self, "map_channels", default_map_channels())
        if self.lidar_channels < 1 or self.map_channels < 0:
            raise ValueError(
                "ModelConfig.lidar_channels must be >= 1 and map_channels >= 0, got "
                f"{self.lidar_channels}, {self.map_channels}"
            )
        if self.history_correlation and not self.history_roi:
            raise ValueError("ModelConfig.history_correlation requires history_roi=True")
        bins = self.lidar_channels // p.t_history
        if self.history_roi and self.history_skip_bins >= bins:
            raise ValueError(
                f"ModelConfig.history_skip_bins must be below the {bins} height bins of a "
                f"sweep, got {self.history_skip_bins}"
            )

    @property
    def in_channels(self) -> int:
        return self.lidar_channels + self.map_channels


#: The ``ModelConfig`` fields of ``ARCHITECTURE_FIELDS`` that shape the first stage (backbone
#: and detection head): a frozen first stage (``TrainConfig.freeze_first_stage``) initialises
#: from a checkpoint when these agree, whatever its second stage.
FIRST_STAGE_FIELDS: tuple[str, ...] = (
    "preset",
    "classes",
    "lidar_channels",
    "map_channels",
    "widths",
    "blocks",
    "fpn_channels",
    "output_stride",
    "first_stage_motion",
)

#: ``ModelConfig`` fields that shape the network's weights or what its inputs mean (the history's
#: height bins): a checkpoint initialises a model (``TrainConfig.init``) only when they agree; the
#: others only change how it is trained or decoded.
ARCHITECTURE_FIELDS: tuple[str, ...] = (
    *FIRST_STAGE_FIELDS,
    "roi_samples",
    "traj_hidden",
    "history_roi",
    "history_samples",
    "history_skip_bins",
    "history_correlation",
)


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """The second-stage loss: vanilla smooth-L1 plus lambda times a scene-compliance term."""

    kind: Annotated[LossKind, tyro.conf.arg(name="loss")] = "ellipse"
    """Scene-compliance term added to the vanilla trajectory loss."""
    truncation: Truncation = "1"
    """Ellipse-loss truncation (Mahalanobis radius); 'none' = untruncated."""
    lam: Annotated[float | None, tyro.conf.arg(name="lambda")] = None
    """Weight lambda of the scene-compliance term; None = per-loss default (offroad 5, ellipse 1.17, point_dtr 1)."""

    def __post_init__(self) -> None:
        if self.kind not in LOSS_KINDS:
            raise ValueError(
                f"LossConfig.kind (--loss) must be one of {list(LOSS_KINDS)}, got {self.kind!r}"
            )
        if self.truncation not in TRUNCATIONS:
            raise ValueError(
                f"LossConfig.truncation (--truncation) must be one of {list(TRUNCATIONS)}, "
                f"got {self.truncation!r}"
            )
        if self.lam is not None and not (
            isinstance(self.lam, (int, float)) and math.isfinite(self.lam) and self.lam >= 0
        ):
            raise ValueError(f"LossConfig.lam (--lambda) must be >= 0 or None, got {self.lam!r}")

    @property
    def lam_effective(self) -> float:
        """lambda: ``lam``, or ``DEFAULT_LAMBDA[kind]`` when ``lam`` is None."""
        return DEFAULT_LAMBDA[self.kind] if self.lam is None else float(self.lam)


#: ``TrainConfig.to_dict`` keys of the ``LossConfig`` fields (the flat keys of ``config.json``).
_LOSS_KEYS = {"kind": "loss", "truncation": "truncation", "lam": "lam"}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Train the joint detection + prediction model (``agents train``).

    Fields marked resumable (:func:`is_resumable`) may differ between a checkpoint and the run
    that continues it with ``--resume``; every other field must match.
    """

    data: str = "data/urban"
    """Dataset directory written by 'scenegym generate'."""
    out: str = _resumable("runs/train")
    """Output directory: checkpoints, metrics.jsonl, config.json."""
    loss_config: Annotated[LossConfig, tyro.conf.OmitArgPrefixes] = dataclasses.field(
        default_factory=LossConfig
    )
    """The second-stage loss."""
    seed: int = 0
    """Seed of torch, numpy, the data order and the DataLoader workers."""
    init: str | None = None
    """Start from the weights of this checkpoint (a pretraining run with the same model; the
    optimizer and the schedule start fresh). None: random initialisation."""
    device: Device = "cpu"
    """Device to train on."""
    split: str = "train"
    """Dataset split to train on."""
    steps: int = _resumable(600)
    """Optimizer steps."""
    stride: int = 1
    """Take every this many frames of a scene as a training sample (10 Hz frames are close to
    duplicates; a stride > 1 saves memory and featurization time)."""
    batch_size: int = 4
    """Samples per step (per process under DDP)."""
    lr: float = 2e-3
    """Peak learning rate (AdamW, one-cycle cosine schedule)."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    warmup: int = 30
    """Linear warm-up steps."""
    grad_clip: float = 10.0
    """Gradient-norm clip; 0 disables."""
    workers: int = _resumable(0)
    """DataLoader worker processes."""
    cache: bool = True
    """Keep featurized samples in memory after the first epoch (the BEV is recomputed otherwise)."""
    freeze_first_stage: bool = False
    """Train the second stage (the trajectory head) alone on the backbone and detection head of
    --init, frozen: their outputs are computed once per sample and kept in memory, so a step
    costs the RoI head alone, and every loss sees the same features and detections."""
    bf16: bool = False
    """bf16 autocast (CPU with AMX, or CUDA)."""
    channels_last: bool = True
    """channels_last memory format for the convolutions."""
    deterministic: bool = True
    """torch.use_deterministic_algorithms (warn-only where an op has none)."""
    threads: int = _resumable(0)
    """torch intra-op threads; 0 = leave torch's default."""
    ckpt_every: int = _resumable(100)
    """Write a checkpoint every this many steps (and at the end)."""
    log_every: int = _resumable(10)
    """Write a metrics.jsonl line every this many steps."""
    resume: bool = _resumable(False)
    """Continue from OUT/checkpoint.pt if it exists."""
    rrd: str | None = _resumable(None)
    """Also log the loss terms to this Rerun file (scenegym.viz.ScalarLogger)."""
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    """The network."""

    def __post_init__(self) -> None:
        if not isinstance(self.loss_config, LossConfig):
            raise ValueError(
                f"TrainConfig.loss_config must be a LossConfig, got {self.loss_config!r}"
            )
        if self.device not in DEVICES:
            raise ValueError(
                f"TrainConfig.device must be one of {list(DEVICES)}, got {self.device!r}"
            )
        for name in ("steps", "batch_size", "stride", "ckpt_every", "log_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.workers < 0 or self.warmup < 0 or self.threads < 0:
            raise ValueError("TrainConfig.workers, warmup and threads must be >= 0")
        _positive("TrainConfig", "lr", self.lr)
        if self.weight_decay < 0 or self.grad_clip < 0:
            raise ValueError("TrainConfig.weight_decay and grad_clip must be >= 0")
        if self.freeze_first_stage and not self.init:
            raise ValueError(
                "TrainConfig.freeze_first_stage needs TrainConfig.init (--init): the checkpoint "
                "whose backbone and detection head are kept"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``config.json``, checkpoints): ``dataclasses.asdict`` with the loss
        fields flat, under the keys ``loss``, ``truncation`` and ``lam``."""
        out: dict[str, Any] = {}
        for key, value in dataclasses.asdict(self).items():
            if key == "loss_config":
                out.update({_LOSS_KEYS[k]: v for k, v in value.items()})
            else:
                out[key] = value
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict` (lists become tuples); also reads the nested form of
        ``dataclasses.asdict``."""
        d = dict(d)
        model: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("model").items()
        }
        if "loss_config" in d:
            loss = LossConfig(**d.pop("loss_config"))
        else:
            loss = LossConfig(**{k: d.pop(key) for k, key in _LOSS_KEYS.items() if key in d})
        return cls(**d, loss_config=loss, model=ModelConfig(**model))
