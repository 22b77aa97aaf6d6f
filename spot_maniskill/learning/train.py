"""Training loops of the object suggester, the placement models (TAXPose-D-lite, dense head) and the MDE.

Common to all: seeded (numpy Generator + torch Generator from ``seed``), AdamW with cosine-decayed LR,
grad-norm clip 1, tqdm progress bar, periodic validation on the held-out seeds, the best-on-validation
weights written to ``out`` (with manifest), and a resumable state (``<out>.state.pt``: model,
optimizer, scheduler, step, RNG states) every ``save_every`` steps; ``resume`` continues from it.

Data: ``data`` is a directory in the `data.py` format, or ``synthetic`` (fresh synthetic scenes every
step; 64 fixed held-out scenes) or ``synthetic:N`` (N fixed synthetic episodes, split by seed).
"""

from __future__ import annotations

import json
import math
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from spot_maniskill.learning import synthetic
from spot_maniskill.learning.checkpoints import save_checkpoint, state_path
from spot_maniskill.learning.data import (
    batches,
    load_demos,
    load_mde_samples,
    split_by_seed,
)
from spot_maniskill.learning.placement import build_batch, transitions_to_items

VAL_SEED_BASE = 900_000_000  # synthetic held-out scenes live far from training seeds


@dataclass
class TrainArgs:
    model: str  # object-suggester | placement | mde
    env: str
    data: str
    out: str
    steps: int = 2000
    seed: int = 0
    resume: bool = False
    placement_model: str = "dense"  # dense | taxposed
    batch_size: int = 0  # 0: model default
    lr: float = 1e-3
    lr_min: float = 5e-5
    save_every: int = 200
    eval_every: int = 200
    val_fraction: float = 0.2
    split_seed: int = 0
    max_minutes: float = 0.0  # stop early (and save) after this wall time; 0 = no limit
    n_val: int = 64
    threads: int = 0
    progress: bool = True
    per_object_labels: bool = False  # MDE: labels averaged over objects (`MDELabels.per_object`)
    extra: dict = field(default_factory=dict)

    @property
    def kind(self) -> str:
        if self.model == "placement":
            return "taxposed" if self.placement_model == "taxposed" else "dense_head"
        return {"object-suggester": "object_suggester", "mde": "mde"}[self.model]


# --- data ----------------------------------------------------------------------------------------
class SyntheticStream:
    """Fresh synthetic transitions: sample i of step s has seed seed*10^7 + s*batch + i."""

    def __init__(self, env: str, seed: int, batch: int):
        self.env, self.seed, self.batch, self.step = env, seed, batch, 0

    def __iter__(self):
        return self

    def __next__(self):
        base = self.seed * 10_000_000 + self.step * self.batch
        self.step += 1
        return [synthetic.make_transition(self.env, base + i) for i in range(self.batch)]


def _demos(args: TrainArgs, batch: int, rng: np.random.Generator):
    """-> (training items or a SyntheticStream, validation transitions, data description)."""
    if args.data == "synthetic":
        val = [synthetic.make_transition(args.env, VAL_SEED_BASE + i) for i in range(args.n_val)]
        return (
            SyntheticStream(args.env, args.seed, batch),
            val,
            {"source": "synthetic-stream", "val_seeds": f"{VAL_SEED_BASE}+[0,{args.n_val})"},
        )
    if args.data.startswith("synthetic:"):
        n = int(args.data.split(":", 1)[1])
        ts = [synthetic.make_transition(args.env, args.seed * 10_000_000 + i) for i in range(n)]
    else:
        ts = load_demos(args.data, None if args.env.startswith("Synth") else args.env)
        # a move of an object the cameras did not see (a cup hidden by the dishes around it) has no action
        # points to learn from; the planner never moves an unseen object either
        n_all = len(ts)
        ts = [t for t in ts if len(t.before.object_points(t.moved_id)) > 0]
        if len(ts) < n_all:
            print(f"skipped {n_all - len(ts)} of {n_all} transitions whose moved object is not visible")
    train, val = split_by_seed(ts, args.val_fraction, args.split_seed)
    if not train:
        train = val
    desc = {"source": args.data, "n_train": len(train), "n_val": len(val), "split_seed": args.split_seed}
    return train, val[: max(args.n_val, 1)], desc


# --- model-specific pieces -----------------------------------------------------------------------
def _make_model(kind: str):
    from spot_maniskill.learning.checkpoints import _registry

    cls, cfg_cls = _registry()[kind]
    return cls(cfg_cls())


def _placement_step(model, ts, rng, gen):
    b = build_batch(transitions_to_items(ts), model.cfg.n_action, model.cfg.n_anchor, rng, gen, augment=True)
    return model.loss(b, gen)


def _object_suggester_step(model, ts, rng, gen):
    from spot_maniskill import se3

    xs, ms, ys = [], [], []
    for t in ts:
        cloud = t.before
        c = cloud.points[cloud.object_ids >= 0].mean(0)
        cloud = SegmentedCloudYaw.rotate(cloud, se3.yaw_about(c, rng.uniform(-np.pi, np.pi)))
        xyz, mask, ids = model.encode_inputs(cloud, rng)
        xs.append(xyz + torch.randn(xyz.shape, generator=gen) * 0.001)
        ms.append(mask)
        positive = set(t.free_ids) if t.free_ids is not None else {t.moved_id}
        ys.append(torch.tensor([float(i in positive) for i in ids]))
    logits = model(torch.cat(xs), torch.cat(ms))
    y = torch.cat(ys)
    loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, y)
    acc = float(((logits > 0).float() == y).float().mean())
    return loss, {"loss": float(loss), "acc": acc}


class SegmentedCloudYaw:
    @staticmethod
    def rotate(cloud, T):
        from spot_maniskill import se3
        from spot_maniskill.cloud import SegmentedCloud

        return SegmentedCloud(se3.apply(T, cloud.points), cloud.object_ids, cloud.classes)


def _mde_tensors(model, samples, scaler, rng):
    xs, ds = [], []
    for s in samples:
        x, d = model.encode_inputs(s.start, [(s.moved_id, s.transform)], rng)
        xs.append(x)
        ds.append(d)
    y = torch.tensor(scaler.transform([s.deviation for s in samples]), dtype=torch.float32)
    return torch.cat(xs), torch.cat(ds), y


def _mde_step(model, samples, rng, gen, scaler):
    x, d, y = _mde_tensors(model, samples, scaler, rng)
    pred = model(x, d)
    loss = torch.nn.functional.mse_loss(pred, y)
    return loss, {"loss": float(loss.detach())}


def mde_eval(model, samples, scaler, seed=0) -> dict:
    from spot_maniskill.learning.metrics import spearman

    model.eval()
    rng = np.random.default_rng(seed)
    preds, ys = [], []
    with torch.no_grad():
        for i in range(0, len(samples), 16):
            x, d, y = _mde_tensors(model, samples[i : i + 16], scaler, rng)
            preds.append(model(x, d))
            ys.append(y)
    p, y = torch.cat(preds), torch.cat(ys)
    model.train()
    return {"n": len(y), "mse": float(((p - y) ** 2).mean()), "spearman": spearman(p.numpy(), y.numpy())}


# --- the loop ------------------------------------------------------------------------------------
def run_training(args: TrainArgs) -> dict:
    if args.threads:
        torch.set_num_threads(args.threads)
    # tiny softmax masses and Adam moments go subnormal, and subnormals make CPU steps ~40x slower
    torch.set_flush_denormal(True)
    kind = args.kind
    torch.manual_seed(args.seed)  # parameter init only; all data randomness below is explicit
    model = _make_model(kind)
    default_batch = {"object_suggester": 8, "taxposed": 4, "dense_head": 8, "mde": 16}[kind]
    batch = args.batch_size or default_batch
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    scaler = None
    if kind == "mde":
        from spot_maniskill.learning.mde import LabelScaler, mde_labels_for

        if args.data.startswith("synthetic"):
            n = int(args.data.split(":", 1)[1]) if ":" in args.data else 512
            samples = [
                synthetic.make_deviation_sample(args.env, args.seed * 10_000_000 + i) for i in range(n)
            ]
        else:
            samples = load_mde_samples(args.data, args.env)
        labels = mde_labels_for(args.env)
        if args.per_object_labels:
            labels = labels.per_object()
        samples = [labels.reduce(s) for s in samples]
        train_s, val_s = split_by_seed(samples, args.val_fraction, args.split_seed)
        lab = asdict(labels)
        scaler = LabelScaler(lab["clip_min"], lab["clip_max"]).fit([s.deviation for s in train_s])
        source, val, desc = (
            train_s,
            val_s,
            {"source": args.data, "n_train": len(train_s), "n_val": len(val_s), "labels": lab},
        )
    else:
        source, val, desc = _demos(args, batch, rng)

    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    total = max(args.steps, 1)

    def set_lr(frac: float) -> float:
        # cosine decay over the budget: the larger of the step fraction and (with max_minutes) the time fraction
        lr = args.lr_min + 0.5 * (args.lr - args.lr_min) * (1 + math.cos(math.pi * min(frac, 1.0)))
        for g in opt.param_groups:
            g["lr"] = lr
        return lr

    step, best, best_metrics, history, elapsed0 = 0, math.inf, {}, [], 0.0
    sp = state_path(args.out)
    if args.resume and sp.is_file():
        st = torch.load(sp, map_location="cpu", weights_only=False)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        step, best, best_metrics, history = st["step"], st["best"], st["best_metrics"], st["history"]
        elapsed0 = st.get("elapsed", 0.0)
        rng.bit_generator.state = st["rng"]
        gen.set_state(st["gen"])
        if isinstance(source, SyntheticStream):
            source.step = st.get("stream_step", step)
    # list data: a shuffled stream from the (possibly restored) rng
    it = source if isinstance(source, SyntheticStream) else batches(source, batch, rng)

    command = "python -m spot_maniskill.train " + " ".join(shlex.quote(a) for a in sys.argv[1:])

    def manifest(metrics):
        return {
            "command": command,
            "env": args.env,
            "data": desc,
            "seed": args.seed,
            "steps": step,
            "batch_size": batch,
            "lr": [args.lr, args.lr_min],
            "metrics": metrics,
            "history": history[-50:],
            "scaler": asdict(scaler) if scaler is not None else None,
            "train_args": {k: v for k, v in asdict(args).items() if k != "extra"},
            "torch": str(torch.__version__),
        }

    def validate():
        model.eval()
        if kind in ("taxposed", "dense_head"):
            from spot_maniskill.learning.metrics import placement_metrics

            m = placement_metrics(model, val, k=10, seed=0)
            score = m["wta_translation_m"] + 0.05 * (1 - m.get("all_modes_covered", 1.0))
        elif kind == "object_suggester":
            from spot_maniskill.learning.metrics import object_suggester_metrics

            m = object_suggester_metrics(model, val)
            score = 1 - m.get("free", m)["f1"]
        else:
            m = mde_eval(model, val, scaler)
            score = m["mse"]
        model.train()
        return score, m

    def save_state():
        torch.save(
            {
                "model": model.state_dict(),
                "opt": opt.state_dict(),
                "elapsed": elapsed0 + time.time() - t_start,
                "step": step,
                "best": best,
                "best_metrics": best_metrics,
                "history": history,
                "rng": rng.bit_generator.state,
                "gen": gen.get_state(),
                "stream_step": getattr(it, "step", step),
            },
            sp,
        )

    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    model.train()
    t_start = time.time()
    bar = tqdm(total=args.steps, initial=step, desc=f"train {kind}", disable=not args.progress, mininterval=5)
    ema = None
    lr = set_lr(step / total)
    while step < args.steps:
        elapsed = elapsed0 + time.time() - t_start
        frac = step / total
        if args.max_minutes:
            frac = max(frac, elapsed / 60 / args.max_minutes)
        lr = set_lr(frac)
        ts = next(it)
        if kind in ("taxposed", "dense_head"):
            loss, stats = _placement_step(model, ts, rng, gen)
        elif kind == "object_suggester":
            loss, stats = _object_suggester_step(model, ts, rng, gen)
        else:
            loss, stats = _mde_step(model, ts, rng, gen, scaler)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        ema = stats["loss"] if ema is None else 0.95 * ema + 0.05 * stats["loss"]
        bar.update(1)
        bar.set_postfix(loss=f"{ema:.4g}", lr=f"{lr:.2g}")
        out_of_time = bool(args.max_minutes) and (elapsed0 + time.time() - t_start) / 60 > args.max_minutes
        last = step >= args.steps or out_of_time
        if step % args.eval_every == 0 or last:
            score, m = validate()
            m = {**m, "train_loss_ema": ema, "step": step, "minutes": (elapsed0 + time.time() - t_start) / 60}
            history.append(m)
            bar.write(json.dumps({"step": step, **{a: v for a, v in m.items() if not isinstance(v, dict)}}))
            if score <= best:
                best, best_metrics = score, m
                save_checkpoint(args.out, model, manifest(m))
        if step % args.save_every == 0 or last:
            save_state()
        if out_of_time:
            break
    bar.close()
    return manifest(best_metrics)


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.train", description="Train SPOT's learned models."
    )
    p.add_argument("model", choices=["object-suggester", "placement", "mde"])
    p.add_argument("--env", required=True, help="env id, e.g. SpotBlockStacking-v1 (or SynthStacking)")
    p.add_argument("--data", required=True, help="demo directory, or synthetic / synthetic:N")
    p.add_argument("--out", required=True, help="checkpoint path, e.g. assets/checkpoints/<env>/<model>.pt")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--model", dest="placement_model", choices=["dense", "taxposed"], default="dense")
    p.add_argument("--batch-size", type=int, default=0)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--save-every", type=int, default=200)
    p.add_argument("--eval-every", type=int, default=200)
    p.add_argument("--max-minutes", type=float, default=0.0)
    p.add_argument("--n-val", type=int, default=64)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--per-object-labels", action="store_true",
        help="mde: average each label over the scene's objects instead of summing (for data of mixed "
             "object counts; the clip bounds are scaled to match)",
    )  # fmt: skip
    a = p.parse_args(argv)
    if a.per_object_labels and a.model != "mde":
        p.error("--per-object-labels applies to the mde model only")
    args = TrainArgs(
        model=a.model,
        env=a.env,
        data=a.data,
        out=a.out,
        steps=a.steps,
        seed=a.seed,
        resume=a.resume,
        placement_model=a.placement_model,
        batch_size=a.batch_size,
        lr=a.lr,
        save_every=a.save_every,
        eval_every=a.eval_every,
        max_minutes=a.max_minutes,
        n_val=a.n_val,
        threads=a.threads,
        progress=not a.no_progress,
        per_object_labels=a.per_object_labels,
    )
    m = run_training(args)
    print(json.dumps({"out": args.out, "steps": m["steps"], "metrics": m["metrics"]}, default=str))
    return 0
