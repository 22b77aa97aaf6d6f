"""Training DP3 on collected demonstrations, and loading a trained policy.

AdamW with cosine-decayed learning rate, gradient-norm clip 1, an exponential moving average of the
weights (what the checkpoint holds, as in DP3), seeded sampling of windows. Every ``save_every`` steps a
resumable state (``<out>.state.pt``) and the checkpoint are written; ``max_minutes`` stops early, saving
both. The checkpoint's manifest (``<out>.manifest.json``) names the data, the command, the parameter count
and the loss curve.
"""

from __future__ import annotations

import copy
import json
import math
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

import spot_maniskill.assets
from spot_maniskill.baselines.dp3.data import WindowDataset, load_demos
from spot_maniskill.baselines.dp3.model import DP3Config, DP3Policy, Normalizer
from spot_maniskill.cli import UsageError

TRAIN_COMMAND = "python -m spot_maniskill.baselines.dp3 train"
SHIPPED_CHECKPOINT = (
    Path(spot_maniskill.assets.__file__).parent / "checkpoints" / "dp3" / "SpotBlockStacking-v1" / "dp3.pt"
)
"""The trained policy shipped with the package (`evaluate`'s default)."""


class PolicyCheckpointError(UsageError):
    pass


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-4
    lr_min: float = 1e-6
    weight_decay: float = 1e-6
    ema_decay: float = 0.995
    seed: int = 0
    max_minutes: float = 0.0
    """Stop (and save) after this wall time; 0: no limit."""
    save_every: int = 250
    threads: int = 0


def state_path(out: Path) -> Path:
    return out.with_suffix(".state.pt")


def manifest_path(out: Path) -> Path:
    return out.with_suffix(".manifest.json")


def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, step: int, decay: float) -> None:
    d = min(decay, (1 + step) / (10 + step))  # short warm-up, as the EMA of Diffusion Policy
    with torch.no_grad():
        for e, p in zip(ema.parameters(), model.parameters()):
            e.mul_(d).add_(p, alpha=1 - d)


def save_policy(policy: DP3Policy, out: Path, manifest: dict) -> None:
    """Write the policy for acting: its weights as float16 (half the size; they load back as float32), its
    normalizers' statistics as they are, and ``manifest`` beside it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".pt.tmp")
    weights = {name for name, _ in policy.named_parameters()}
    sd = {k: v.half() if k in weights else v for k, v in policy.state_dict().items()}
    torch.save({"kind": "dp3", "config": policy.config.to_dict(), "state_dict": sd}, tmp)
    tmp.replace(out)
    manifest_path(out).write_text(json.dumps(manifest, indent=1))


def load_policy(path: Path) -> DP3Policy:
    """The trained policy of a checkpoint (eval mode); a missing file names the command that trains one."""
    path = Path(path)
    if not path.is_file():
        raise PolicyCheckpointError(
            f"{path} does not exist: train it with `{TRAIN_COMMAND} --data DEMOS --out {path}` (demos from "
            "`python -m spot_maniskill.baselines.dp3 collect`)"
        )
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if ck.get("kind") != "dp3":
        raise PolicyCheckpointError(f"{path} is not a DP3 checkpoint (kind {ck.get('kind')!r})")
    config = DP3Config.from_dict(ck["config"])
    sd = ck["state_dict"]
    policy = DP3Policy(
        config,
        Normalizer(sd["state_low"], sd["state_high"]),
        Normalizer(sd["action_low"], sd["action_high"]),
    )
    policy.load_state_dict(sd)
    return policy.eval()


def train(
    data: Path,
    out: Path,
    model_config: DP3Config | None = None,
    config: TrainConfig | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Train on the demonstrations of the `collect` folder ``data``; returns the manifest."""
    model_config, config = model_config or DP3Config(), config or TrainConfig()
    from tqdm import tqdm

    if config.threads:
        torch.set_num_threads(config.threads)
    demos = load_demos(data)
    dataset = WindowDataset(demos, model_config)
    gen = torch.Generator().manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = DP3Policy(
        model_config, Normalizer.fit(dataset.all_states()), Normalizer.fit(dataset.all_actions())
    )
    ema = copy.deepcopy(model)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.steps, eta_min=config.lr_min)
    step, curve, minutes_before = 0, [], 0.0
    if resume and state_path(out).is_file():
        st = torch.load(state_path(out), map_location="cpu", weights_only=False)
        model.load_state_dict(st["model"])
        ema.load_state_dict(st["ema"])
        opt.load_state_dict(st["optimizer"])
        sched.load_state_dict(st["scheduler"])
        gen.set_state(st["torch_rng"])
        rng.bit_generator.state = st["numpy_rng"]
        step, curve, minutes_before = st["step"], st["curve"], st["minutes"]
    manifest = {
        "kind": "dp3",
        "command": "python -m spot_maniskill.baselines.dp3 " + shlex.join(sys.argv[1:]),
        "data": {
            "source": str(data),
            "n_demos": len(demos),
            "n_frames": int(sum(len(d) for d in demos)),
        },
        "model_config": model_config.to_dict(),
        "train_config": asdict(config),
        "n_parameters": model.n_parameters(),
    }
    t0 = time.perf_counter()

    def save() -> None:
        minutes = minutes_before + (time.perf_counter() - t0) / 60
        manifest.update(steps=step, minutes=round(minutes, 2), loss_curve=curve)
        save_policy(ema, out, manifest)
        torch.save(
            {
                "model": model.state_dict(),
                "ema": ema.state_dict(),
                "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(),
                "torch_rng": gen.get_state(),
                "numpy_rng": rng.bit_generator.state,
                "step": step,
                "curve": curve,
                "minutes": minutes,
            },
            state_path(out),
        )

    bar = tqdm(total=config.steps, initial=step, desc="train DP3", disable=not progress)
    running = math.nan
    model.train()
    while step < config.steps:
        batch = dataset.batch(rng.integers(0, len(dataset), config.batch_size))
        loss = model.loss(batch, gen)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        _ema_update(ema, model, step, config.ema_decay)
        step += 1
        running = float(loss) if math.isnan(running) else 0.98 * running + 0.02 * float(loss)
        bar.update(1)
        bar.set_postfix(loss=f"{running:.4f}")
        if step % 50 == 0:
            curve.append([step, round(running, 5)])
        out_of_time = config.max_minutes and (time.perf_counter() - t0) / 60 >= config.max_minutes
        if step % config.save_every == 0 or step == config.steps or out_of_time:
            save()
        if out_of_time:
            break
    bar.close()
    if not manifest_path(out).is_file() or json.loads(manifest_path(out).read_text())["steps"] != step:
        save()
    return manifest
