"""Typed records that cross package boundaries: ground-truth targets, training samples, detections.

Each record is a frozen dataclass whose docstring gives every field's shape, dtype and units, with
a ``validate()`` that raises ``ValueError`` naming the field. They are read-only mappings too
(``record["boxes"]``, ``dict(record)``), so that ``torch.utils.data.default_collate`` batches a
list of :class:`TrainingSample` into a plain dict of stacked tensors, and Gymnasium ``info`` dicts
can be built from them.

All coordinates are in the ego frame of the record's frame (x forward, y left, metres; heading in
radians); a box is ``(x, y, l, w, theta)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np

from scenegym.scene import CLASS_GROUPS

__all__ = ["Array", "Targets", "TrainingSample", "Detections"]

#: A numpy array or a torch tensor (records built by the learner hold tensors).
Array = Any


def _dtype_name(value: Any) -> str:
    """``"float32"``, ``"bool"``, ``"int64"``... of a numpy array or torch tensor."""
    dtype = value.dtype
    return str(dtype).removeprefix("torch.")


def _check(record: str, name: str, value: Any, shape: tuple[int | None, ...], dtype: str) -> None:
    if not hasattr(value, "shape") or not hasattr(value, "dtype"):
        raise ValueError(f"{record}.{name} must be an array, got {type(value).__name__}")
    got = tuple(value.shape)
    ok = len(got) == len(shape) and all(s is None or s == g for s, g in zip(shape, got))
    if not ok:
        want = ", ".join("*" if s is None else str(s) for s in shape)
        raise ValueError(f"{record}.{name} must have shape [{want}], got {list(got)}")
    if _dtype_name(value) != dtype:
        raise ValueError(f"{record}.{name} must be {dtype}, got {_dtype_name(value)}")


class _MappingRecord(Mapping[str, Any]):
    """Read-only mapping over a dataclass's fields (``_keys`` of them)."""

    _keys: ClassVar[tuple[str, ...]] = ()

    def __getitem__(self, key: str) -> Any:
        if key not in self._keys:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)


@dataclasses.dataclass(frozen=True, eq=False)
class Targets(_MappingRecord):
    """Ground truth of one frame, padded to ``A`` actor slots (``scenegym.targets.make_targets``).

    Slots ``[:n]`` hold the actors valid at the frame (not the SDV) whose centre is inside the
    grid; the other slots are zeros with every mask False.

    Attributes:
        boxes: float32 ``[A, 5]`` current boxes.
        future: float32 ``[A, T_f, 5]`` boxes at t = 1..T_f (zeros where not valid).
        future_valid: bool ``[A, T_f]``.
        inside: float32 ``[A, T_f]``: the paper's I*, 1 where the valid future box's four corners
            lie on drivable cells of the grid.
        valid: bool ``[A]`` slot holds an actor.
        classes: int64 ``[A]`` indices into ``scenegym.scene.ACTOR_CLASSES``.
        ids: int64 ``[A]`` stable actor ids.
        parked: bool ``[A]``.
        velocity: float32 ``[A, 2]`` velocity [m/s] in the frame's ego frame, from the true track
            (the displacement since the previous frame over ``dt``; speed times heading where the
            actor has no previous frame). The constant-velocity baselines start from it.
        yaw_rate: float32 ``[A]`` heading change since the previous frame over ``dt`` [rad/s].
        n_actors: actors before truncation to ``A`` slots.
    """

    boxes: Array
    future: Array
    future_valid: Array
    inside: Array
    valid: Array
    classes: Array
    ids: Array
    parked: Array
    velocity: Array
    yaw_rate: Array
    n_actors: int

    _keys: ClassVar[tuple[str, ...]] = (
        "boxes",
        "future",
        "future_valid",
        "inside",
        "valid",
        "classes",
        "ids",
        "parked",
        "velocity",
        "yaw_rate",
    )

    def validate(self) -> Targets:
        """Check shapes and dtypes (numpy arrays or torch tensors); returns self."""
        a = tuple(self.boxes.shape)[0] if hasattr(self.boxes, "shape") else 0
        t = tuple(self.future.shape)[1] if getattr(self.future, "ndim", 0) == 3 else None
        spec: dict[str, tuple[tuple[int | None, ...], str]] = {
            "boxes": ((a, 5), "float32"),
            "future": ((a, t, 5), "float32"),
            "future_valid": ((a, t), "bool"),
            "inside": ((a, t), "float32"),
            "valid": ((a,), "bool"),
            "classes": ((a,), "int64"),
            "ids": ((a,), "int64"),
            "parked": ((a,), "bool"),
            "velocity": ((a, 2), "float32"),
            "yaw_rate": ((a,), "float32"),
        }
        for name, (shape, dtype) in spec.items():
            _check("Targets", name, getattr(self, name), shape, dtype)
        if int(self.n_actors) < int(self.valid.sum()):
            raise ValueError(
                f"Targets.n_actors must be >= the valid slots ({int(self.valid.sum())}), "
                f"got {self.n_actors}"
            )
        return self


@dataclasses.dataclass(frozen=True, eq=False)
class TrainingSample(_MappingRecord):
    """One training sample (``scenegym.dataset.SceneDataset``): BEV inputs and targets of a frame.

    As a mapping its keys are ``lidar``, ``map``, ``drivable``, the targets as ``gt_*``
    (``gt_boxes``, ``gt_future``, ``gt_future_valid``, ``gt_inside``, ``gt_valid``,
    ``gt_classes``, ``gt_ids``, ``gt_parked``, ``gt_velocity``, ``gt_yaw_rate``), ``scene_index`` and ``frame``; a list of samples
    collates (``torch.utils.data.default_collate``) into a dict of batched tensors with those keys.

    Attributes:
        lidar: float32 ``[V*T_h, n_x, n_y]`` LiDAR occupancy, channel ``t*V + v``.
        map: float32 ``[M, n_x, n_y]`` map raster (``scenegym.bev.BEV_MAP_LAYERS``).
        drivable: float32 ``[n_x, n_y]`` drivable mask D.
        targets: the frame's :class:`Targets` (torch tensors).
        scene_index: index of the scene in its dataset.
        frame: frame index in the scene.
    """

    lidar: Array
    map: Array
    drivable: Array
    targets: Targets
    scene_index: Array
    frame: Array

    _keys: ClassVar[tuple[str, ...]] = (
        "lidar",
        "map",
        "drivable",
        *(f"gt_{k}" for k in Targets._keys),
        "scene_index",
        "frame",
    )

    def __getitem__(self, key: str) -> Any:
        if key.startswith("gt_") and key in self._keys:
            return getattr(self.targets, key[3:])
        return super().__getitem__(key)

    def validate(self) -> TrainingSample:
        """Check shapes and dtypes; returns self."""
        grid = tuple(self.drivable.shape)
        if len(grid) != 2:
            raise ValueError(f"TrainingSample.drivable must be [n_x, n_y], got {list(grid)}")
        _check("TrainingSample", "lidar", self.lidar, (None, *grid), "float32")
        _check("TrainingSample", "map", self.map, (None, *grid), "float32")
        _check("TrainingSample", "drivable", self.drivable, grid, "float32")
        _check("TrainingSample", "scene_index", self.scene_index, (), "int64")
        _check("TrainingSample", "frame", self.frame, (), "int64")
        self.targets.validate()
        return self


@dataclasses.dataclass(frozen=True, eq=False)
class Detections(_MappingRecord):
    """``K`` scored detections with their predicted trajectories (an env action, a model output).

    Attributes:
        scores: float32 ``[K]`` in [0, 1].
        boxes: float32 ``[K, 5]`` current boxes.
        trajectories: float32 ``[K, T_f, 5]`` predicted boxes at t = 1..T_f.
        classes: int64 ``[K]`` indices into ``scenegym.scene.CLASS_GROUPS`` (vehicle,
            pedestrian, cyclist); None: every detection is a vehicle.
    """

    scores: Array
    boxes: Array
    trajectories: Array
    classes: Array = None

    _keys: ClassVar[tuple[str, ...]] = ("scores", "boxes", "trajectories")

    @classmethod
    def from_action(cls, action: Any, k: int, t_future: int) -> Detections:
        """Validate an env action and wrap it, cast to float32.

        ``action`` maps exactly the keys ``scores [K]``, ``boxes [K, 5]`` and
        ``trajectories [K, T_f, 5]`` to arrays of real numbers: numpy arrays of any integer or
        float dtype, nested lists or tuples (anything ``np.asarray`` takes), or torch tensors
        (read with ``.detach().cpu()``; torch is not imported here). Each value is cast to
        float32 as Gymnasium envs do (a float32 numpy array is used as it is, without a copy).

        Raises:
            ValueError: naming the field, for a missing/extra key, a value that is not an array
                of real numbers (strings, objects, complex or bool values, ragged lists), a
                wrong shape, or a value that is NaN or inf (or beyond the float32 range).
        """
        keys = list(cls._keys)
        if not isinstance(action, Mapping):
            raise ValueError(f"action must be a dict with keys {keys}, got {type(action).__name__}")
        if set(action) - {"classes"} != set(keys):
            got = sorted(action, key=str)
            raise ValueError(
                f"action must have exactly the keys {keys} (and optionally 'classes'), got {got}"
            )
        shapes = {"scores": (k,), "boxes": (k, 5), "trajectories": (k, t_future, 5)}
        values = {name: cls._action_array(name, action[name], shapes[name]) for name in keys}
        classes = None
        if "classes" in action:
            classes = cls._action_classes(action["classes"], k)
        return cls(values["scores"], values["boxes"], values["trajectories"], classes)

    @staticmethod
    def _action_classes(value: Any, k: int) -> np.ndarray:
        """``action["classes"]`` as int64 ``[K]`` indices into ``CLASS_GROUPS``."""
        module = type(value).__module__
        if module == "torch" or module.startswith("torch."):
            value = value.detach().cpu().numpy()
        array = np.asarray(value)
        n = len(CLASS_GROUPS)
        if array.shape != (k,) or array.dtype.kind not in "iu" and k > 0:
            raise ValueError(
                f"action['classes'] must be {k} integers indexing {list(CLASS_GROUPS)}, got "
                f"shape {list(array.shape)} of dtype {array.dtype}"
            )
        array = array.astype(np.int64)
        if array.size and (array.min() < 0 or array.max() >= n):
            raise ValueError(
                f"action['classes'] must index {list(CLASS_GROUPS)} (0..{n - 1}), got values "
                f"in [{array.min()}, {array.max()}]"
            )
        return array

    @staticmethod
    def _action_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
        """``action[name]`` as a float32 numpy array of ``shape`` (see ``Detections.from_action``)."""
        module = type(value).__module__
        if module == "torch" or module.startswith("torch."):
            tensor = value.detach().cpu()
            if tensor.is_floating_point():
                tensor = tensor.float()  # float32 anyway, and bfloat16 has no numpy dtype
            value = tensor.numpy()
        try:
            array = np.asarray(value)
        except (TypeError, ValueError) as exc:  # ragged nested lists
            raise ValueError(
                f"action['{name}'] must be an array of numbers of shape {list(shape)}, "
                f"got {type(value).__name__} ({exc})"
            ) from None
        if array.dtype.kind not in "iuf":
            raise ValueError(
                f"action['{name}'] must hold real numbers (an integer or float array), "
                f"got {type(value).__name__} of dtype {array.dtype}"
            )
        if array.shape != shape:
            raise ValueError(
                f"action['{name}'] must have shape {list(shape)}, got {list(array.shape)}"
            )
        with np.errstate(over="ignore"):
            array = array.astype(np.float32, copy=False)
        if not np.all(np.isfinite(array)):
            raise ValueError(
                f"action['{name}'] must be finite (and within the float32 range), got NaN or inf"
            )
        return array

    @property
    def k(self) -> int:
        return int(self.scores.shape[0])

    def validate(self) -> Detections:
        """Check shapes and dtypes (float32 numpy arrays or tensors); returns self."""
        k = int(self.scores.shape[0]) if getattr(self.scores, "ndim", 0) == 1 else -1
        _check("Detections", "scores", self.scores, (None,), "float32")
        _check("Detections", "boxes", self.boxes, (k, 5), "float32")
        _check("Detections", "trajectories", self.trajectories, (k, None, 5), "float32")
        if self.classes is not None:
            _check("Detections", "classes", self.classes, (k,), "int64")
        return self

    def select(self, index: Any) -> Detections:
        """The detections at ``index`` (a boolean mask or integer indices over K)."""
        classes = None if self.classes is None else self.classes[index]
        return Detections(self.scores[index], self.boxes[index], self.trajectories[index], classes)

    def copy(self) -> Detections:
        classes = None if self.classes is None else self.classes.copy()
        return Detections(self.scores.copy(), self.boxes.copy(), self.trajectories.copy(), classes)
