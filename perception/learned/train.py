"""Training OrganNet on a ``vinebench dataset`` folder: seeded, resumable, with a loss log.

Files next to the weights ``out`` (e.g. ``organs.pt``):
  * ``organs.pt.ckpt``: checkpoint (model, optimizer, step, both RNG states), written every
    ``checkpoint_every`` steps; a run restarted with the same settings resumes from it and
    ends with the same weights as an uninterrupted run;
  * ``organs.log.jsonl``: one line per ``log_every`` steps with the mean losses and the
    learning rate (plus wall-clock seconds, the only thing that differs between runs).

Loss: class-weighted cross-entropy + soft Dice over the five organ classes (thin canes and
small nodes are a tiny share of the pixels) + smooth-L1 on the centre offsets of organ pixels.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from perception.learned.data import load_samples, make_batch, read_split
from perception.learned.model import NUM_CLASSES, STRIDE, ModelConfig, OrganNet, count_parameters, load_weights, save_weights
from vbcommon.files import InputError, read_json_file

#: Cross-entropy weights: background, main_cordon, arm, spur, cane, node.
CLASS_WEIGHTS = (0.5, 1.0, 1.5, 2.0, 2.0, 3.0)


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 3000
    batch: int = 8
    crop: int = 256  # px, square training crops; a multiple of the network stride (model.STRIDE)
    lr: float = 3e-3  # peak AdamW learning rate, after a linear warm-up, cosine decay to 0
    warmup: int = 100  # steps
    weight_decay: float = 1e-4
    offset_weight: float = 1.0
    seed: int = 0
    checkpoint_every: int = 100
    log_every: int = 10


def checkpoint_path(out: str | os.PathLike) -> Path:
    out = Path(out)
    return out.with_name(out.name + ".ckpt")


def log_path(out: str | os.PathLike) -> Path:
    out = Path(out)
    return out.with_name(out.stem + ".log.jsonl")


def learning_rate(step: int, cfg: TrainConfig) -> float:
    """Learning rate at ``step`` (0-based): linear warm-up, then cosine decay to 0 at ``cfg.steps``."""
    warm = min(1.0, (step + 1) / max(1, cfg.warmup))
    return cfg.lr * warm * 0.5 * (1.0 + math.cos(math.pi * min(step, cfg.steps) / cfg.steps))


def losses(y: torch.Tensor, sem: torch.Tensor, off_t: torch.Tensor, cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """Loss terms for network output ``y`` (B, 8, H, W), labels (B, H, W), offset targets (B, 2, H, W)."""
    logits, off = y[:, :NUM_CLASSES], y[:, NUM_CLASSES:]
    ce = F.cross_entropy(logits, sem, weight=torch.tensor(CLASS_WEIGHTS, device=y.device))
    probs = torch.softmax(logits, dim=1)[:, 1:]
    onehot = F.one_hot(sem, NUM_CLASSES).permute(0, 3, 1, 2)[:, 1:].to(probs.dtype)
    inter = (probs * onehot).sum((0, 2, 3))
    dice = 1.0 - ((2 * inter + 1.0) / (probs.sum((0, 2, 3)) + onehot.sum((0, 2, 3)) + 1.0)).mean()
    fg = (sem > 0).unsqueeze(1).expand_as(off)
    offset = F.smooth_l1_loss(off[fg], off_t[fg], beta=0.1) if fg.any() else off.sum() * 0.0
    total = ce + dice + cfg.offset_weight * offset
    return {"loss": total, "ce": ce, "dice": dice, "offset": offset}


def _dataset_meta(data_dir: Path) -> dict:
    try:
        d = read_json_file(data_dir / "dataset.json")
    except InputError:
        return {}
    if not isinstance(d, dict):
        return {}
    return {k: d[k] for k in ("format", "seeds", "views_per_vine", "split", "counts") if k in d}


def train(data_dir: str | os.PathLike, out: str | os.PathLike, cfg: TrainConfig, *, device: torch.device | str = "cpu",
          resume: bool = True, split: str = "train", progress: bool = True,
          model_config: ModelConfig | None = None, init: str | os.PathLike | None = None) -> dict:
    """Train on ``split`` of ``data_dir`` and write the weights to ``out``; returns a summary dict.

    ``init``: a weights file to start from (fine-tuning; its architecture replaces ``model_config``).

    With ``resume`` and an existing checkpoint written with the same settings, training
    continues from it. Raises ValueError when the checkpoint's settings differ (the message
    names the setting) or ``cfg`` is unusable.
    """
    from tqdm import tqdm

    if cfg.crop % STRIDE or cfg.crop <= 0:
        raise ValueError(f"crop {cfg.crop}: must be a positive multiple of {STRIDE} px")
    if cfg.steps <= 0 or cfg.batch <= 0:
        raise ValueError("steps and batch must be positive")
    data_dir, out, device = Path(data_dir), Path(out), torch.device(device)
    coco = read_split(data_dir, split)
    if not coco["images"]:
        raise ValueError(f"{data_dir / (split + '.json')}: no images to train on")
    samples = load_samples(data_dir, coco, progress=progress)
    if min(min(s.semantic.shape) for s in samples) < cfg.crop:
        raise ValueError(f"crop {cfg.crop}: larger than the smallest image side; pass a smaller --crop")

    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    # channels_last: oneDNN's fast convolution layout on CPU (about 1.5x per step here).
    init_meta: dict = {}
    if init is not None:
        start, init_meta = load_weights(init)
        model_config = start.config
    model = OrganNet(model_config)
    if init is not None:
        model.load_state_dict(start.state_dict())
    model = model.to(device, memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step = 0
    ckpt, log = checkpoint_path(out), log_path(out)
    settings = {k: v for k, v in asdict(cfg).items() if k not in ("checkpoint_every", "log_every")}
    settings["model"] = model.config.to_dict()
    settings["images"] = len(samples)
    if init is not None:
        settings["init"] = {"file": Path(init).name, "train": init_meta.get("train")}
    if resume and ckpt.exists():
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        for k, v in settings.items():
            if state["settings"].get(k) != v:
                raise ValueError(f"{ckpt}: written with {k}={state['settings'].get(k)!r}, now {v!r}; "
                                 f"use the same settings or delete the checkpoint")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step = int(state["step"])
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        kept = [ln for ln in log.read_text().splitlines() if json.loads(ln)["step"] <= step] if log.exists() else []
        log.write_text("".join(ln + "\n" for ln in kept))
    else:
        log.parent.mkdir(parents=True, exist_ok=True)
        log.write_text("")

    model.train()
    t0 = time.perf_counter()
    acc: dict[str, float] = {}
    bar = tqdm(total=cfg.steps, initial=step, desc="train", unit="step", disable=not progress)
    with log.open("a") as log_file:
        while step < cfg.steps:
            x, sem, off = (torch.from_numpy(a).to(device) for a in make_batch(samples, rng, cfg.batch, cfg.crop))
            x = x.contiguous(memory_format=torch.channels_last)
            for g in opt.param_groups:
                g["lr"] = learning_rate(step, cfg)
            terms = losses(model(x), sem, off, cfg)
            opt.zero_grad(set_to_none=True)
            terms["loss"].backward()
            opt.step()
            step += 1
            for k, v in terms.items():
                acc[k] = acc.get(k, 0.0) + float(v.detach())
            if step % cfg.log_every == 0 or step == cfg.steps:
                n = (step - 1) % cfg.log_every + 1
                row = {"step": step, **{k: round(v / n, 6) for k, v in acc.items()},
                       "lr": learning_rate(step - 1, cfg), "elapsed_s": round(time.perf_counter() - t0, 2)}
                log_file.write(json.dumps(row) + "\n")
                log_file.flush()
                bar.set_postfix(loss=f"{row['loss']:.3f}")
                acc = {}
            if step % cfg.checkpoint_every == 0 and step < cfg.steps:
                _save_checkpoint(ckpt, model, opt, step, rng, settings)
            bar.update(1)
    bar.close()
    meta = {"train": settings, "dataset": _dataset_meta(data_dir), "split": split,
            "parameters": count_parameters(model)}
    save_weights(out, model, meta)
    ckpt.unlink(missing_ok=True)
    return {"weights": str(out), "steps": step, "elapsed_s": round(time.perf_counter() - t0, 2), **meta}


def _save_checkpoint(path: Path, model: OrganNet, opt: torch.optim.Optimizer, step: int, rng: np.random.Generator,
                     settings: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "settings": settings}, tmp)
    os.replace(tmp, path)
