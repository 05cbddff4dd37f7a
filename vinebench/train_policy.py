"""Train an approach policy on ApproachCut-v0 with stable-baselines3: progress bar, checkpoints, resume.

Checkpoints go to ``<out>.ckpt/`` beside the policy file (``policy.zip`` -> ``policy.zip.ckpt/``):
``model.zip`` (the algorithm, optimizer state included), ``replay_buffer.pkl`` (off-policy algorithms)
and ``state.json`` (the steps done and the :class:`vinebench.policy.PolicySpec` of the run); with
model selection (:class:`Selection`) also ``best_model.zip`` and ``best.json``. Each file
is written to a temporary name and renamed, so an interrupted run (Ctrl-C, SIGTERM) leaves the last
complete checkpoint; ``resume=True`` continues from it to the total ``steps``. The policy file itself is
written once, at the end, atomically.

Determinism: the algorithm, the environment's episodes and the vine draws all follow ``seed``;
torch runs on one CPU thread. A resumed run continues from the checkpoint's state but is not
bit-identical to an uninterrupted one (the episode in progress at the checkpoint starts afresh).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from vinebench.errors import UsageError
from vinebench.policy import ALGOS, PolicySpec, add_spec, make_env, require_sb3

#: Algorithm options (stable-baselines3 keyword arguments) beyond its defaults, per algorithm. The
#: networks are small: the observation has 40 numbers and the CPU is shared. SAC's entropy weight starts
#: at 0.01, not 1: the step rewards are ~0.01 and the cut bonus 10 comes once, so a weight of 1 makes
#: the longest (stalled) episodes the most rewarding until the weight has tuned itself down.
HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    "sac": {"learning_rate": 3e-4, "batch_size": 256, "gamma": 0.99, "train_freq": 1, "gradient_steps": 1,
            "ent_coef": "auto_0.01", "policy_kwargs": {"net_arch": [128, 128]}},
    "ppo": {"learning_rate": 3e-4, "n_steps": 1024, "batch_size": 64, "gamma": 0.99,
            "policy_kwargs": {"net_arch": [128, 128], "log_std_init": -1.0}},
}
#: SAC's uniformly random first steps (capped at a quarter of a short run).
LEARNING_STARTS = 2000


def algo_class(algo: str):
    """The stable-baselines3 class of ``algo`` (sac, ppo)."""
    sb3 = require_sb3()
    return {"sac": sb3.SAC, "ppo": sb3.PPO}[algo]


def checkpoint_dir(out: Path) -> Path:
    """``policy.zip`` -> ``policy.zip.ckpt``: where the run's checkpoints live."""
    out = Path(out)
    return out.with_name(out.name + ".ckpt")


def _save_atomic(write: Callable[[str], None], path: Path, suffix: str) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it onto ``path``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _checkpointable(spec: PolicySpec) -> dict[str, Any]:
    """The parts of a spec a resumed run must share with its checkpoint (all but the steps and extras)."""
    d = spec.to_json()
    d.pop("steps")
    d.pop("extra")
    return d


def read_checkpoint(ckpt: Path) -> dict[str, Any] | None:
    """``state.json`` of a checkpoint folder (None when there is no complete checkpoint)."""
    state = ckpt / "state.json"
    if not state.is_file() or not (ckpt / "model.zip").is_file():
        return None
    try:
        return json.loads(state.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise UsageError(f"{state}: unreadable checkpoint state ({exc}); remove {ckpt} to start afresh") from None


def save_checkpoint(model, ckpt: Path, spec: PolicySpec, steps_done: int, wall_s: float) -> None:
    """Model, replay buffer (off-policy) and state, each renamed into place; state last, so a checkpoint
    whose state.json names N steps has its model of N steps."""
    from vbcommon.files import atomic_write_text

    ckpt.mkdir(parents=True, exist_ok=True)
    _save_atomic(model.save, ckpt / "model.zip", ".zip")
    if hasattr(model, "save_replay_buffer"):
        _save_atomic(model.save_replay_buffer, ckpt / "replay_buffer.pkl", ".pkl")
    atomic_write_text(ckpt / "state.json", json.dumps({"steps_done": steps_done, "wall_s": round(wall_s, 1),
                                                       "spec": spec.to_json()}, indent=1) + "\n")


def _callback(total: int, done: int, every: int, on_checkpoint: Callable[[Any, int], None], progress: bool):
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class Progress(BaseCallback):
        """A tqdm bar on stderr (steps, episodes, recent success rate) and a checkpoint every ``every`` steps."""

        def _on_training_start(self) -> None:
            self.bar = tqdm(total=total, initial=done, unit="step", desc="train-policy", disable=not progress,
                            dynamic_ncols=True)
            self.outcomes: list[bool] = []

        def _on_step(self) -> bool:
            self.bar.update(1)
            for info, finished in zip(self.locals.get("infos", ()), self.locals.get("dones", ())):
                if finished:
                    self.outcomes = (self.outcomes + [bool(info.get("success"))])[-100:]
                    self.bar.set_postfix(episodes=len(self.outcomes), success=f"{sum(self.outcomes) / len(self.outcomes):.2f}",
                                         refresh=False)
            if self.num_timesteps % every == 0 and self.num_timesteps < total:
                on_checkpoint(self.model, self.num_timesteps)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return Progress()


class Selection:
    """Model selection on development vines: every checkpoint's policy (its mean action) runs the same
    ``episodes`` episodes on ``vine_seeds`` (reset seeds from ``seed``); the best by success rate, then by
    mean time to the cut, is kept as ``best_model.zip`` (``best.json``: its steps and scores) and becomes
    the policy file. Choose vines apart from the training vines and from any held-out set."""

    def __init__(self, spec: PolicySpec, vine_seeds: range, episodes: int, ckpt: Path, seed: int = 0) -> None:
        import numpy as np

        self.spec, self.ckpt = spec, ckpt
        self.vine_seeds, self.episodes = vine_seeds, episodes
        self.env = make_env(spec, vine_seeds).unwrapped
        self.reset_seeds = [int(x) for x in np.random.default_rng(seed).integers(2**31, size=episodes)]
        best = ckpt / "best.json"
        self.best: dict[str, Any] | None = json.loads(best.read_text()) if best.is_file() else None

    @staticmethod
    def _key(score: dict[str, Any]) -> tuple[float, float]:
        t = score["time_to_cut_s"]
        return score["success_rate"], -(t if t is not None else float("inf"))

    def score(self, model) -> dict[str, Any]:
        """Success rate and mean time to the cut [s] (successful episodes) of ``model``'s mean action."""
        from vinebench.eval_policy import run_episode
        from vinebench.policy import LoadedPolicy

        act = LoadedPolicy(Path(), self.spec, model, "").act
        eps = [run_episode(self.env, s, act) for s in self.reset_seeds]
        times = [e.time_to_cut_s for e in eps if e.success]
        return {"success_rate": sum(e.success for e in eps) / len(eps),
                "time_to_cut_s": round(sum(times) / len(times), 4) if times else None}

    def consider(self, model, steps: int) -> None:
        """Score the model at ``steps``; keep it when it beats the best so far."""
        from vbcommon.files import atomic_write_text

        score = {"steps": steps, **self.score(model), "episodes": self.episodes,
                 "vine_seeds": [self.vine_seeds.start, self.vine_seeds.stop]}
        if self.best is None or self._key(score) > self._key(self.best):
            self.ckpt.mkdir(parents=True, exist_ok=True)
            _save_atomic(model.save, self.ckpt / "best_model.zip", ".zip")
            atomic_write_text(self.ckpt / "best.json", json.dumps(score, indent=1) + "\n")
            self.best = score


def train(spec: PolicySpec, out: Path, *, checkpoint_every: int, resume: bool = False,
          progress: bool = True, select_on: range | None = None, select_episodes: int = 40) -> dict[str, Any]:
    """Train ``spec.steps`` environment steps in total (continuing a checkpoint with ``resume``) and write
    the policy zip ``out`` atomically. Returns a summary (steps trained, wall time [s], checkpoint folder,
    the selected checkpoint). PPO trains whole rollouts (``n_steps``, at most 1024), so a run may end up to
    one rollout beyond ``spec.steps``; the file records the steps trained. ``select_on``: the
    :class:`Selection`'s vines (None: the last model is the policy)."""
    import torch

    from vinebench.io import output_file

    if spec.algo not in ALGOS:
        raise UsageError(f"--algo {spec.algo!r}: choose one of {', '.join(ALGOS)}")
    cls = algo_class(spec.algo)
    torch.set_num_threads(1)
    ckpt = checkpoint_dir(out)
    state = read_checkpoint(ckpt) if resume else None
    if resume and state is None:
        raise UsageError(f"--resume: no checkpoint in {ckpt} (train without --resume first)")
    env = make_env(spec, range(*spec.vine_seeds))
    done, wall0 = 0, 0.0
    if state is not None:
        if _checkpointable(PolicySpec.from_json(state["spec"], str(ckpt))) != _checkpointable(spec):
            raise UsageError(f"--resume: the checkpoint in {ckpt} was trained with other options "
                             f"({json.dumps(_checkpointable(PolicySpec.from_json(state['spec'], str(ckpt))))}); "
                             "give the same options, or remove the folder")
        done, wall0 = int(state["steps_done"]), float(state.get("wall_s", 0.0))
        if done >= spec.steps:
            raise UsageError(f"--steps {spec.steps}: the checkpoint in {ckpt} has {done} steps already; ask for more")
        model = cls.load(str(ckpt / "model.zip"), env=env, device="cpu")
        if (ckpt / "replay_buffer.pkl").is_file() and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(str(ckpt / "replay_buffer.pkl"))
        model.set_random_seed(spec.seed + done)
    else:
        kw = dict(HYPERPARAMETERS[spec.algo])
        if spec.algo == "sac":
            kw.update(learning_starts=min(LEARNING_STARTS, spec.steps // 4), buffer_size=max(spec.steps, 1000))
        else:  # PPO collects whole rollouts: a short run gets one of its own length
            n = min(kw["n_steps"], spec.steps)
            kw.update(n_steps=n, batch_size=kw["batch_size"] if n % kw["batch_size"] == 0 else n)
        model = cls("MlpPolicy", env, seed=spec.seed, device="cpu", verbose=0, **kw)
    selection = Selection(spec, select_on, select_episodes, ckpt) if select_on is not None else None
    t0 = time.perf_counter()

    def on_checkpoint(m, n: int) -> None:
        save_checkpoint(m, ckpt, spec.with_steps(n), n, wall0 + time.perf_counter() - t0)
        if selection is not None:
            selection.consider(m, n)

    model.learn(total_timesteps=spec.steps - done, reset_num_timesteps=state is None,
                callback=_callback(spec.steps, done, checkpoint_every, on_checkpoint, progress))
    wall = wall0 + time.perf_counter() - t0
    steps = int(model.num_timesteps)  # PPO ends its last rollout: up to n_steps - 1 beyond the steps asked
    save_checkpoint(model, ckpt, spec.with_steps(steps), steps, wall)
    extra = {**spec.extra, "train_wall_s": round(wall, 1), "steps_trained": steps,
             "hyperparameters": HYPERPARAMETERS[spec.algo], "unplannable_vines": sorted(env.unwrapped.unplannable)}
    chosen = steps
    if selection is not None:
        selection.consider(model, steps)
        chosen = int(selection.best["steps"])
        extra["selection"] = selection.best
    final = PolicySpec(spec.env_id, spec.env_kwargs, spec.vine_seeds, spec.algo, chosen, spec.seed, spec.residual,
                       spec.obs_layout, extra)
    with output_file(out) as tmp:
        if selection is not None:
            shutil.copyfile(ckpt / "best_model.zip", tmp)
        else:
            model.save(str(tmp))
        add_spec(tmp, final)
    return {"steps": steps, "resumed_from": done, "wall_s": wall, "checkpoints": str(ckpt),
            "selected": selection.best if selection is not None else None}
