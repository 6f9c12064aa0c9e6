"""Trial: where a model's 3 s error comes from (`docs/trials/2026-12-17_error_decomposition`).

For every vehicle of a quarter of the test samples (every 4th of the 1020 at stride 10), with a
detection matched to it (score >= --score, IoU >= 0.5; the detections' box at t = 0) and with the
second stage run on its ground-truth box (oracle), split the 3 s error in the true box's frame
into along-heading and across-heading parts, beside constant velocity from the true track, and
record the t = 0 localisation error, the predicted over the true 3 s displacement along the
heading, and constant velocity at the true velocity started from the detected box (what a
model that knew every actor's true velocity would score with this detector's boxes). Moving: more than 1 m between t = 0 and 3 s (``scenegym.evaluation.MOVING_DISTANCE``).

    .venv/bin/python docs/trials/2026-12-17_error_decomposition/run.py CKPT_DIR TEST_DATA OUT.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from agents.evaluate import load_model
from agents.train import open_dataset
from scenegym.evaluation import MOVING_DISTANCE
from scenegym.metrics import match_detections

SPEED_BINS = ((0.0, 3.0), (3.0, 6.0), (6.0, 10.0), (10.0, 40.0))


def actor_rows(model, batch, score: float) -> dict[str, list[list[float]]]:
    """Per (detected or oracle) vehicle: moved, along/across 3 s error, t = 0 error, constant
    velocity's along/across error, predicted and true displacement along the heading, speed,
    and the 3 s error of constant velocity at the true velocity from this (detected) box."""
    t_f = model.t_future
    dt = 0.1
    dets, oracle = model.infer(batch, oracle=True)
    rows: dict[str, list[list[float]]] = {"detected": [], "oracle": []}
    for i, det in enumerate(dets):
        valid = batch["gt_valid"][i].bool()
        gt = batch["gt_boxes"][i][valid].double().numpy()
        fut = batch["gt_future"][i][valid].double().numpy()
        fv = batch["gt_future_valid"][i][valid].numpy().astype(bool)
        vel = batch["gt_velocity"][i][valid].double().numpy()
        cls = batch["gt_classes"][i][valid].numpy()
        keep = (det.scores >= score).numpy()
        boxes = det.boxes.double().numpy()[keep]
        traj = det.trajectories.double().numpy()[keep]
        match = match_detections(boxes, det.scores.numpy()[keep], gt)
        pairs = [("detected", g, boxes[d], traj[d]) for d, g in enumerate(match.tolist()) if g >= 0]
        ot = oracle[i].double().numpy()
        pairs += [("oracle", g, gt[g], ot[g]) for g in range(gt.shape[0])]
        for kind, g, box, tr in pairs:
            if cls[g] != 0 or not fv[g, t_f - 1]:  # vehicles (ACTOR_CLASSES[0]) with a 3 s truth
                continue
            th = gt[g, 4]
            u = np.array([np.cos(th), np.sin(th)])
            n = np.array([-u[1], u[0]])
            e3 = tr[t_f - 1, :2] - fut[g, t_f - 1, :2]
            e0 = box[:2] - gt[g, :2]
            cv = gt[g, :2] + vel[g] * t_f * dt - fut[g, t_f - 1, :2]
            true_disp = fut[g, t_f - 1, :2] - gt[g, :2]
            cv_box = box[:2] + vel[g] * t_f * dt - fut[g, t_f - 1, :2]  # true motion, this box
            rows[kind].append([
                float(np.linalg.norm(true_disp)), e3 @ u, e3 @ n, float(np.linalg.norm(e0)),
                cv @ u, cv @ n, (tr[t_f - 1, :2] - box[:2]) @ u, true_disp @ u,
                float(np.linalg.norm(vel[g])), float(np.linalg.norm(cv_box)),
            ])  # fmt: skip
    return rows


def summarise(a: np.ndarray) -> dict[str, float]:
    rms = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
    return {
        "n": int(a.shape[0]),
        "l2_3s": float(np.hypot(a[:, 1], a[:, 2]).mean()),
        "cv_l2_3s": float(np.hypot(a[:, 4], a[:, 5]).mean()),
        "cv_from_box_l2_3s": float(a[:, 9].mean()),
        "along_rms": rms(a[:, 1]),
        "across_rms": rms(a[:, 2]),
        "along_bias": float(a[:, 1].mean()),
        "cv_along_rms": rms(a[:, 4]),
        "cv_across_rms": rms(a[:, 5]),
        "t0_error": float(a[:, 3].mean()),
        "displacement_ratio": float(a[:, 6].sum() / max(a[:, 7].sum(), 1e-9)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt")
    p.add_argument("test_data")
    p.add_argument("out")
    p.add_argument("--score", type=float, default=0.4)
    p.add_argument("--every", type=int, default=4)
    args = p.parse_args()
    torch.set_num_threads(1)
    model, _ = load_model(args.ckpt, torch.device("cpu"))
    ds = open_dataset(args.test_data, "all", 10)
    loader = DataLoader(Subset(ds, list(range(0, len(ds), args.every))), batch_size=4)
    rows: dict[str, list[list[float]]] = {"detected": [], "oracle": []}
    for batch in loader:
        for k, r in actor_rows(model, batch, args.score).items():
            rows[k] += r
    out: dict[str, dict[str, float]] = {}
    for kind, r in rows.items():
        a = np.array(r)
        moving = a[:, 0] > MOVING_DISTANCE
        out[f"{kind}/moving"] = summarise(a[moving])
        out[f"{kind}/static"] = summarise(a[~moving])
        for lo, hi in SPEED_BINS:
            sel = moving & (a[:, 8] >= lo) & (a[:, 8] < hi)
            if sel.any():
                out[f"{kind}/moving/speed_{lo:g}_{hi:g}"] = summarise(a[sel])
    for k, v in out.items():
        print(k, json.dumps({m: round(x, 3) for m, x in v.items()}))
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
