"""``agents train``: train the joint detection + prediction model on a scenegym dataset.

Reads top to bottom: parse the config, seed everything, open the dataset, build the model and
optimizer, resume if asked, then loop: batch -> named loss terms -> check finite -> step ->
log -> checkpoint. Runs the same on CUDA, and under ``torchrun`` as DDP (gloo on the CPU).

GPU / the paper's preset: generate the dataset with ``scenegym generate --preset paper`` and
train with ``agents train --model.preset paper --device cuda --bf16 --batch-size 8 --steps 20000
--model.widths 64 128 192 --model.fpn-channels 128``; ``torchrun --nproc_per_node N -m
agents.train ...`` runs DDP (nccl on CUDA, gloo on the CPU), ``--batch-size`` per process.

Reproducibility: the data order is a pure function of ``(seed, step)`` and every RNG state is
in the checkpoint, so a killed run continued with ``--resume`` ends with the same weights and
the same metrics as a straight run.

Integrity: ``--out`` and ``--rrd`` are checked before any work; a checkpoint carries the sha256
of its contents (:func:`state_digest`), verified on load; ``--resume`` drops a torn last line of
``metrics.jsonl`` (a run killed while writing it).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pickle
import random
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Dataset, Sampler

from agents.config import (
    ARCHITECTURE_FIELDS,
    FIRST_STAGE_FIELDS,
    LossConfig,
    ModelConfig,
    TrainConfig,
    resume_mismatch,
)
from agents.frozen import FirstStageCache, SecondStageView, freeze_first_stage
from agents.model import MultiXNet
from agents.model.history import history_occupancy
from scenegym import cli_support
from scenegym.dataset import SceneDataset
from scenegym.progress import progress as progress_bar
from scenegym.viz import ScalarLogger

__all__ = [
    "CheckpointChecksumError",
    "NonFiniteLossError",
    "UnverifiedCheckpointWarning",
    "main",
    "train",
    "open_dataset",
    "CachedDataset",
    "load_checkpoint",
    "init_weights",
    "build_model",
    "save_checkpoint_atomic",
    "seed_everything",
    "state_digest",
]

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"
#: The key of a checkpoint that holds ``"sha256:" + state_digest(state)``.
CHECKSUM_KEY = "checksum"
_BINARY_KEYS = ("lidar", "map", "drivable")


class NonFiniteLossError(RuntimeError):
    """A loss term became NaN or infinite."""


class CheckpointChecksumError(ValueError):
    """A checkpoint whose contents do not match its stored checksum (the message names it)."""


class UnverifiedCheckpointWarning(UserWarning):
    """A checkpoint written before checkpoints carried a checksum: loaded without verification."""


def open_dataset(
    path: str | os.PathLike[str], split: str, stride: int = 1, val_fraction: float = 0.1
) -> SceneDataset:
    """Open a scenegym dataset directory (every ``stride``-th frame of each scene is a sample;
    the last ``val_fraction`` of the scenes are the ``val`` split).

    Raises:
        FileNotFoundError: the directory (or its manifest) does not exist.
        ValueError: the directory is not a readable scenegym dataset, or the split is empty.
    """
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(
            f"dataset directory {str(root)!r} does not exist; create one with "
            f"'scenegym generate --scenario urban --scenes N --seed 0 --out {root}'"
        )
    try:
        ds = SceneDataset(root, split=split, stride=stride, val_fraction=val_fraction)
    except FileNotFoundError as e:
        raise FileNotFoundError(f"{root} is not a scenegym dataset: {e}") from e
    except (OSError, KeyError, json.JSONDecodeError) as e:
        raise ValueError(f"dataset {str(root)!r} is corrupt or unreadable: {e}") from e
    if len(ds) == 0:
        raise ValueError(f"dataset {str(root)!r} has no samples in split {split!r}")
    return ds


class _Bits:
    """A binary tensor stored as packed bits (``np.packbits``): 1/8 of a uint8 copy."""

    __slots__ = ("bits", "shape")

    def __init__(self, t: torch.Tensor) -> None:
        self.shape = tuple(t.shape)
        self.bits = np.packbits(t.numpy().astype(bool, copy=False).reshape(-1))

    def float(self) -> torch.Tensor:
        n = int(np.prod(self.shape))
        flat = np.unpackbits(self.bits, count=n).astype(np.float32)
        return torch.from_numpy(flat.reshape(self.shape))


class CachedDataset(Dataset):
    """Keeps samples in memory after their first read; binary rasters are stored as packed
    bits (a cpu-preset sample takes about 0.3 MB).

    :meth:`fill` reads every sample once in index order: a ``SceneDataset`` keeps only a few
    decoded scenes, so reading in a shuffled order would decode a scene for almost every sample.
    """

    def __init__(self, base: Dataset) -> None:
        self.base = base
        self.cache: dict[int, dict[str, Any]] = {}
        #: ``(index, t_history) -> `` per-sweep occupancy (packed bits), beside the samples.
        self.histories: dict[tuple[int, int, int], Any] = {}

    def __len__(self) -> int:
        return len(self.base)  # type: ignore[arg-type]

    def _load(self, index: int) -> dict[str, Any]:
        item = self.cache.get(index)
        if item is None:
            sample = self.base[index]
            item = {
                k: (_Bits(v) if k in _BINARY_KEYS and _is_binary(v) else v)
                for k, v in sample.items()
            }
            self.cache[index] = item
        return item

    def fill(self, progress: bool = True) -> CachedDataset:
        """Read (featurize) every sample once, in order; returns self."""
        for i in progress_bar(range(len(self)), desc="featurize", disable=not progress):
            self._load(i)
        return self

    def scene(self, index: int) -> Any:
        return self.base.scene(index)  # type: ignore[attr-defined]

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.item(index)

    def history(self, index: int, t_history: int, skip_bins: int = 0) -> torch.Tensor:
        """``(T_h, n_x, n_y)`` per-sweep occupancy of sample ``index``'s ``lidar`` above
        ``skip_bins`` height bins (``history_occupancy``), computed on the first call and kept
        as packed bits."""
        key = (index, t_history, skip_bins)
        if key not in self.histories:
            lidar = self._load(index)["lidar"]
            lidar = lidar.float() if isinstance(lidar, _Bits) else lidar
            occ = history_occupancy(lidar[None].float(), t_history, skip_bins)[0]
            self.histories[key] = _Bits(occ) if _is_binary(occ) else occ
        return self.histories[key].float()

    def item(self, index: int, keys: Sequence[str] | None = None) -> dict[str, torch.Tensor]:
        """Sample ``index`` with only ``keys`` (None: all), unpacking only their rasters."""
        item = self._load(index)
        keys = list(item) if keys is None else keys
        item = {k: item[k] for k in keys if k in item}
        return {k: (v.float() if k in _BINARY_KEYS else v) for k, v in item.items()}


def _is_binary(t: torch.Tensor) -> bool:
    return bool(((t == 0) | (t == 1)).all())


class StepSampler(Sampler[list[int]]):
    """Batches as a pure function of the step: epoch ``e`` is a permutation seeded by
    ``(seed, e)``; global position ``p = step * B * world + rank * B + k``.

    Args:
        n: dataset size.
        batch_size: per-process batch size ``B``.
        seed: data-order seed.
        start: first step to yield.
        steps: last step (exclusive).
        rank, world: DDP position.
    """

    def __init__(
        self,
        n: int,
        batch_size: int,
        seed: int,
        start: int,
        steps: int,
        rank: int = 0,
        world: int = 1,
    ) -> None:
        self.n, self.b, self.seed = n, batch_size, seed
        self.start, self.steps, self.rank, self.world = start, steps, rank, world
        self._perms: dict[int, np.ndarray] = {}

    def _perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._perms:
            rng = np.random.default_rng([self.seed, epoch])
            self._perms = {epoch: rng.permutation(self.n)}
        return self._perms[epoch]

    def batch(self, step: int) -> list[int]:
        base = step * self.b * self.world + self.rank * self.b
        return [int(self._perm((base + k) // self.n)[(base + k) % self.n]) for k in range(self.b)]

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start, self.steps):
            yield self.batch(step)

    def __len__(self) -> int:
        return max(0, self.steps - self.start)


def _worker_init(worker_id: int) -> None:
    # Each worker's torch seed is derived by the DataLoader from its generator; mirror it into
    # numpy and random so that any augmentation there is reproducible too.
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)  # noqa: NPY002 -- third-party code may draw from the global RNG
    random.seed(seed)


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 -- the global RNG, for third-party code
    torch.manual_seed(seed)


def build_model(
    model_cfg: ModelConfig, loss_cfg: LossConfig, device: torch.device, channels_last: bool
) -> MultiXNet:
    model = MultiXNet(model_cfg, loss_cfg).to(device)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    return model


def _digest_update(h: Any, obj: Any) -> None:
    """Feed ``obj`` to the hash ``h`` in a canonical form: type tags, lengths, raw tensor bytes."""
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy())
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"A{a.dtype.str}{a.shape};".encode())
        h.update(pickle.dumps(a) if a.dtype.hasobject else a.reshape(-1).view(np.uint8))
    elif isinstance(obj, dict):
        h.update(f"D{len(obj)};".encode())
        for key, value in obj.items():
            _digest_update(h, key)
            _digest_update(h, value)
    elif isinstance(obj, (list, tuple)):
        h.update(f"{'L' if isinstance(obj, list) else 'U'}{len(obj)};".encode())
        for value in obj:
            _digest_update(h, value)
    elif obj is None or isinstance(obj, (bool, int, float, str, bytes)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    else:
        h.update(f"P{type(obj).__qualname__};".encode())
        h.update(pickle.dumps(obj))


def state_digest(state: dict[str, Any]) -> str:
    """The sha256 (hex) of a checkpoint's contents, its ``checksum`` entry left out.

    Computed on the loaded objects (every tensor's dtype, shape and bytes; every other value by
    type and ``repr``), not on the file, so it does not depend on how ``torch.save`` lays it out.
    """
    h = hashlib.sha256()
    _digest_update(h, {k: v for k, v in state.items() if k != CHECKSUM_KEY})
    return h.hexdigest()


def save_checkpoint_atomic(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` to a temporary name in the same directory, then ``os.replace``.

    The file holds ``state`` plus its checksum (``"checksum": "sha256:<state_digest>"``), which
    :func:`load_checkpoint` verifies.
    """
    state = {**state, CHECKSUM_KEY: f"sha256:{state_digest(state)}"}
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load_checkpoint(
    path: str | os.PathLike[str], map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Load a training checkpoint and verify its checksum.

    A checkpoint without a checksum (written by an older version) loads with an
    :class:`UnverifiedCheckpointWarning`.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is unreadable or not an agents checkpoint;
            :class:`CheckpointChecksumError` when its contents do not match its checksum (a
            corrupted file). The messages name the file.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {str(p)!r} does not exist")
    try:
        state = torch.load(p, map_location=map_location, weights_only=False)
    except Exception as e:  # torch raises several types for a truncated or foreign file
        raise ValueError(f"checkpoint {str(p)!r} is corrupt or not a checkpoint: {e}") from e
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise ValueError(f"checkpoint {str(p)!r} lacks 'model'/'config'; not an agents checkpoint")
    stored = state.get(CHECKSUM_KEY)
    if stored is None:
        warnings.warn(
            f"checkpoint {str(p)!r} has no checksum (written by an older version); "
            "loaded without verification",
            UnverifiedCheckpointWarning,
            stacklevel=2,
        )
    elif not isinstance(stored, str) or stored != f"sha256:{state_digest(state)}":
        raise CheckpointChecksumError(
            f"checkpoint {str(p)!r} is corrupt: its contents do not match its sha256 checksum"
        )
    return state


def init_weights(
    model: MultiXNet,
    path: str,
    model_cfg: ModelConfig,
    device: torch.device,
    first_stage: bool = False,
) -> int:
    """Load the weights of checkpoint ``path`` into ``model`` (``TrainConfig.init``).

    With ``first_stage`` (a frozen first stage) only the first stage's architecture must match
    (``FIRST_STAGE_FIELDS``): its weights are loaded, and the second stage's too where its
    architecture matches as well; otherwise the second stage keeps its fresh initialisation
    (a new trajectory head on a pretrained detector).

    Returns:
        The step the checkpoint was written at.

    Raises:
        FileNotFoundError, ValueError: a missing or corrupt checkpoint, or one of another model
            (the message names the differing ``ModelConfig`` fields).
    """
    state = load_checkpoint(path, map_location=device)
    saved = config_from_dict(state["config"]).model
    differ = [k for k in ARCHITECTURE_FIELDS if getattr(saved, k) != getattr(model_cfg, k)]
    if first_stage and differ and not set(differ) & set(FIRST_STAGE_FIELDS):
        weights = {
            k: v for k, v in state["model"].items() if k.startswith(("backbone.", "det_head."))
        }
        model.load_state_dict(weights, strict=False)
        return int(state["step"])
    if differ:
        raise ValueError(f"--init {path!r} was trained with a different model: {differ}")
    model.load_state_dict(state["model"])
    return int(state["step"])


def config_from_dict(d: dict[str, Any]) -> TrainConfig:
    """Rebuild a ``TrainConfig`` from a checkpoint's ``config`` (``TrainConfig.to_dict``)."""
    return TrainConfig.from_dict(d)


def _rng_state() -> dict[str, Any]:
    state = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _lr_lambda(cfg: TrainConfig) -> Callable[[int], float]:
    def f(step: int) -> float:
        if step < cfg.warmup:
            return (step + 1) / (cfg.warmup + 1)
        span = max(1, cfg.steps - cfg.warmup)
        return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, (step - cfg.warmup) / span)))

    return f


def _resolve_model_config(cfg: TrainConfig, sample: dict[str, torch.Tensor]) -> ModelConfig:
    """Channels from the data (the config's values when they already agree)."""
    return dataclasses.replace(
        cfg.model,
        lidar_channels=int(sample["lidar"].shape[0]),
        map_channels=int(sample["map"].shape[0]),
    )


def _to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def _write_text_atomic(path: Path, text: str) -> None:
    """``text`` to a temporary name beside ``path``, then ``os.replace``."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop metric lines past ``step`` (written by a run killed after its last checkpoint).

    An unparseable last line is one torn by a kill while it was written: it is dropped with a
    warning. An unparseable line before it is an error naming the file and the line.

    Raises:
        ValueError: a line other than the last is not a JSON object with an integer ``step``.
    """
    if not path.exists():
        return
    numbered = [(n, ln) for n, ln in enumerate(path.read_text().splitlines(), 1) if ln.strip()]
    keep = []
    for k, (number, line) in enumerate(numbered):
        try:
            record = json.loads(line)
            ok = isinstance(record, dict) and isinstance(record.get("step"), int)
        except json.JSONDecodeError:
            if k == len(numbered) - 1:
                warnings.warn(
                    f"{path}:{number}: dropped the torn last line of the metrics "
                    "(a run killed while writing it)",
                    stacklevel=3,
                )
                break
            raise ValueError(
                f"{path}:{number}: not a JSON line; the metrics file is corrupt"
            ) from None
        if not ok:
            raise ValueError(f"{path}:{number}: not a metrics record (a JSON object with 'step')")
        if record["step"] <= step:
            keep.append(line)
    _write_text_atomic(path, "".join(ln + "\n" for ln in keep))


def _check_outputs(cfg: TrainConfig) -> None:
    """Fail before any work when ``--out`` or ``--rrd`` cannot be written."""
    cli_support.check_output_path(cfg.out, directory=True, label="--out")
    if cfg.rrd:
        if not cfg.rrd.endswith(".rrd"):
            raise ValueError(f"--rrd must end in .rrd, got {cfg.rrd!r}")
        cli_support.check_output_path(cfg.rrd, label="--rrd")


def train(
    cfg: TrainConfig,
    *,
    callback: Callable[[int, dict[str, float]], None] | None = None,
    progress: bool = True,
    dataset: Any = None,
    first_stage_cache: FirstStageCache | None = None,
) -> dict[str, Any]:
    """Run one training job.

    Args:
        cfg: the run.
        callback: called as ``callback(step, terms)`` after every optimizer step (``step`` counts
            from 1); an exception raised there stops the run like a kill would.
        progress: show a progress bar (rank 0).
        dataset: use this dataset instead of opening ``cfg.data`` (``compare`` shares one
            in-memory copy between runs).
        first_stage_cache: with ``cfg.freeze_first_stage``, the first-stage outputs of
            ``dataset`` for ``cfg.init``'s weights (``compare`` shares one between the runs of
            a pretraining); computed here when None.

    Returns:
        ``{"out": dir, "step": final step, "last": last logged terms, "seconds": wall time,
        "seconds_per_step": mean}``.

    Raises:
        NonFiniteLossError: a loss term is NaN or infinite (the message names it).
        FileNotFoundError, ValueError: bad dataset directory, bad checkpoint or config, an
            output (``cfg.out``, ``cfg.rrd``) that cannot be written (checked before any work:
            ``scenegym.cli_support.OutputPathError``), a corrupt line in ``metrics.jsonl``.
    """
    _check_outputs(cfg)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    distributed = world > 1
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but torch.cuda.is_available() is False")
    if distributed and not dist.is_initialized():
        dist.init_process_group("nccl" if cfg.device == "cuda" else "gloo")
    if cfg.device == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
        if device.type == "cuda":
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
            torch.backends.cudnn.benchmark = False
    seed_everything(cfg.seed)

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT
    metrics_path = out / METRICS

    if dataset is None:
        dataset = open_dataset(cfg.data, cfg.split, cfg.stride)
        if cfg.cache and cfg.workers == 0:
            dataset = CachedDataset(dataset).fill(progress and rank == 0)
    model_cfg = _resolve_model_config(cfg, dataset[0])
    cfg = dataclasses.replace(cfg, model=model_cfg)
    model = build_model(model_cfg, cfg.loss_config, device, cfg.channels_last)
    trainable = list(model.parameters())
    if cfg.freeze_first_stage:
        if distributed:
            raise ValueError("TrainConfig.freeze_first_stage runs in one process (no DDP)")
        trainable = freeze_first_stage(model)
    optimizer = torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _lr_lambda(cfg))

    start = 0
    resuming = cfg.resume and ckpt_path.exists()
    if cfg.init and not resuming:
        init_weights(model, cfg.init, model_cfg, device, first_stage=cfg.freeze_first_stage)
    if resuming:
        state = load_checkpoint(ckpt_path, map_location=device)
        saved = config_from_dict(state["config"])
        mismatch = resume_mismatch(saved, cfg)
        if mismatch:
            raise ValueError(f"--resume: the checkpoint was written with different {mismatch}")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        _set_rng_state(state["rng"])
        start = int(state["step"])
        if rank == 0:
            _truncate_metrics(metrics_path, start)
    elif rank == 0 and metrics_path.exists():
        metrics_path.unlink()
    if rank == 0:
        _write_text_atomic(out / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")

    cache = None
    if cfg.freeze_first_stage:
        cache = first_stage_cache
        if cache is None or len(cache) != len(dataset):
            cache = FirstStageCache(model, dataset, device, progress and rank == 0)
        t_history = model.t_history if model_cfg.history_roi else None
        dataset = SecondStageView(
            dataset, t_history=t_history, skip_bins=model_cfg.history_skip_bins
        )
    train_model: torch.nn.Module = model
    if distributed:
        train_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    sampler = StepSampler(len(dataset), cfg.batch_size, cfg.seed, start, cfg.steps, rank, world)
    generator = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    loader = DataLoader(
        dataset,
        batch_sampler=sampler,
        num_workers=cfg.workers,
        worker_init_fn=_worker_init if cfg.workers else None,
        generator=generator,
        pin_memory=device.type == "cuda",
        persistent_workers=False,
    )

    scalars = None
    if cfg.rrd and rank == 0:
        scalars = ScalarLogger(cfg.rrd)

    model.train()
    if cfg.freeze_first_stage:
        freeze_first_stage(model)
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.bf16)
    bar = progress_bar(
        total=cfg.steps,
        initial=start,
        desc="train",
        disable=not progress or rank != 0,
    )
    last: dict[str, float] = {}
    t0 = time.perf_counter()
    step = start
    metrics_file = metrics_path.open("a") if rank == 0 else None
    try:
        for batch in loader:
            batch = _to_device(batch, device)
            with autocast:
                if cache is not None:
                    feats, motion, dets = cache.gather(batch["index"].tolist(), device)
                    dets_or_none = dets if model.config.roi_detections > 0 else None
                    terms = model.second_stage_losses(batch, feats, motion, dets_or_none)
                else:
                    terms = train_model(batch)
            terms = {k: v.float() for k, v in terms.items()}
            for name, value in terms.items():
                if not torch.isfinite(value):
                    raise NonFiniteLossError(
                        f"loss term {name!r} is {value.item()} at step {step + 1}; stopping "
                        f"(last finite terms: {last or 'none'})"
                    )
            total = torch.stack(list(terms.values())).sum()
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            values = torch.stack([total.detach(), *[v.detach() for v in terms.values()]])
            if distributed:
                dist.all_reduce(values)
                values /= world
            last = {"total": float(values[0]), **{k: float(v) for k, v in zip(terms, values[1:])}}
            if rank == 0 and (step % cfg.log_every == 0 or step == cfg.steps):
                record = {"step": step, "lr": scheduler.get_last_lr()[0], **last}
                assert metrics_file is not None
                metrics_file.write(json.dumps(record) + "\n")
                metrics_file.flush()
                if scalars is not None:
                    scalars.log(step, {f"train/{k}": v for k, v in last.items()})
            if step % cfg.ckpt_every == 0 or step == cfg.steps:
                if rank == 0:
                    save_checkpoint_atomic(
                        ckpt_path,
                        {
                            "step": step,
                            "config": cfg.to_dict(),
                            "model": model.state_dict(),
                            "optimizer": optimizer.state_dict(),
                            "scheduler": scheduler.state_dict(),
                            "rng": _rng_state(),
                        },
                    )
                if distributed:
                    dist.barrier()
            bar.update(1)
            bar.set_postfix(total=f"{last['total']:.3f}", refresh=False)
            if callback is not None:
                callback(step, last)
    finally:
        bar.close()
        if metrics_file is not None:
            metrics_file.close()
        if scalars is not None:
            scalars.close()
    seconds = time.perf_counter() - t0
    done = step - start
    return {
        "out": str(out),
        "step": step,
        "last": last,
        "seconds": seconds,
        "seconds_per_step": seconds / max(done, 1),
    }


@cli_support.returns_exit_code
def main(argv: list[str] | None = None) -> int:
    """``agents train``: returns 0 on success, 1 on a non-finite loss, 2 on bad input."""
    cfg = cli_support.parse(
        TrainConfig, argv, prog="agents train", description=(__doc__ or "").split("\n\n")[0]
    )
    try:
        result = train(cfg)
    except NonFiniteLossError as e:
        print(f"agents train: {e}", file=sys.stderr)
        return 1
    except (FileNotFoundError, ValueError) as e:
        print(f"agents train: error: {e}", file=sys.stderr)
        return 2
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    if int(os.environ.get("RANK", "0")) == 0:
        print(
            f"trained {result['step']} steps in {result['seconds']:.1f} s "
            f"({result['seconds_per_step']:.3f} s/step); checkpoint {Path(result['out']) / CHECKPOINT}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
