"""Score a learned approach policy against the scripted approach on the same held-out episodes.

Each episode is an ApproachCut-v0 reset of :class:`vinebench.envs.many_vines.ManyVines` over the
held-out vines with a reset seed drawn from one generator (``seed``); the learned policy (its mean
action) and the scripted approach (:func:`vinebench.envs.scripted.scripted_twist`) each run it from the
same start. Per controller:

* ``success_rate``: cuts that succeed by the trial's rules, with the Wilson 95 % interval;
* ``time_to_cut_s``: simulated time from the episode's start to the shear's closing command [s], mean
  over the successful episodes (bootstrap 95 % interval); ``episode_time_s``: simulated time of the
  whole episode (to the closing, the damage or the time limit) over all episodes;
* ``peak_force_n``: per episode the largest contact force [N] on a protected structure (posts, wires,
  trunk, main cordon, kept canes), approach and closing; its mean over episodes and its maximum;
* ``damage``: episodes ended by a protected contact above the scoring force limit.

``paired`` holds policy minus scripted per episode: success, the time to the cut over episodes both
cut, the peak force; each with a paired bootstrap 95 % interval.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np

from vinebench.evaluation.intervals import bootstrap_mean_interval, wilson_interval

FORMAT = "vinebench.policy_eval/1"
CONTROLLERS = ("policy", "scripted")
_RESET_SEED_BOUND = 2**31


@dataclass(frozen=True)
class Episode:
    """One controller's run of one episode: times [s], force [N]."""

    reset_seed: int
    vine_seed: int
    target: str
    success: bool
    cut: bool
    damage: bool
    reason: str | None
    episode_time_s: float
    time_to_cut_s: float | None
    peak_force_n: float

    @property
    def failure(self) -> str:
        """Why a failed episode failed: the scoring's reason, ``damage`` or ``time limit``."""
        return self.reason or ("damage" if self.damage else "missed" if self.cut else "time limit")


def run_episode(env, reset_seed: int, act: Callable[[dict], np.ndarray]) -> Episode:
    """One episode of ``env`` (:class:`~vinebench.envs.many_vines.ManyVines`) from ``reset_seed``, driven by
    ``act(obs) -> twist``."""
    from sim.scene import TIMESTEP_S

    obs, info = env.reset(seed=reset_seed)
    dt = env.current.n_sub * TIMESTEP_S
    steps, peak, done = 0, 0.0, False
    while not done:
        obs, _, terminated, truncated, info = env.step(act(obs))
        steps += 1
        peak = max(peak, float(info.get("protected_force_n", 0.0)), float(info.get("closing_force_n", 0.0)))
        done = terminated or truncated
    t = round(steps * dt, 4)
    return Episode(reset_seed, int(info["vine_seed"]), env.current.cut.target.id, bool(info.get("success", False)),
                   bool(info.get("cut", False)), bool(info.get("damage", False)), info.get("reason"), t,
                   t if info.get("cut") else None, round(peak, 4))


def _summary(eps: list[Episode], rng: np.random.Generator) -> dict[str, Any]:
    n, ok = len(eps), [e for e in eps if e.success]
    cut_t = [e.time_to_cut_s for e in ok]
    forces = [e.peak_force_n for e in eps]
    return {
        "episodes": n,
        "success_rate": len(ok) / n,
        "success_rate_95": wilson_interval(len(ok), n),
        "time_to_cut_s": float(np.mean(cut_t)) if cut_t else None,
        "time_to_cut_s_95": bootstrap_mean_interval(cut_t, rng),
        "episode_time_s": float(np.mean([e.episode_time_s for e in eps])),
        "peak_force_n_mean": float(np.mean(forces)),
        "peak_force_n_mean_95": bootstrap_mean_interval(forces, rng),
        "peak_force_n_max": float(np.max(forces)),
        "damage": sum(e.damage for e in eps),
        "failures": dict(sorted(Counter(e.failure for e in eps if not e.success).items())),
    }


def _paired(a: list[Episode], b: list[Episode], rng: np.random.Generator) -> dict[str, Any]:
    succ = [float(x.success) - float(y.success) for x, y in zip(a, b)]
    both = [x.time_to_cut_s - y.time_to_cut_s for x, y in zip(a, b) if x.success and y.success]
    force = [x.peak_force_n - y.peak_force_n for x, y in zip(a, b)]
    return {
        "success": float(np.mean(succ)), "success_95": bootstrap_mean_interval(succ, rng),
        "time_to_cut_s": float(np.mean(both)) if both else None, "time_to_cut_s_95": bootstrap_mean_interval(both, rng),
        "time_pairs": len(both),
        "peak_force_n": float(np.mean(force)), "peak_force_n_95": bootstrap_mean_interval(force, rng),
    }


def evaluate(policy, vine_seeds: range, episodes: int, seed: int = 0, progress: bool = True) -> dict[str, Any]:
    """Run ``episodes`` held-out episodes on the vines of ``vine_seeds`` with ``policy``
    (:class:`vinebench.policy.LoadedPolicy`) and with the scripted approach; the ``vinebench.policy_eval/1``
    document (module docstring)."""
    from tqdm import tqdm

    from vinebench.envs.scripted import scripted_twist
    from vinebench.policy import make_env

    env = make_env(policy.spec, vine_seeds).unwrapped  # the Dict observation: both controllers read it
    rng = np.random.default_rng(seed)
    reset_seeds = [int(s) for s in rng.integers(_RESET_SEED_BOUND, size=episodes)]
    runs: dict[str, list[Episode]] = {c: [] for c in CONTROLLERS}
    for s in tqdm(reset_seeds, desc="eval-policy", unit="episode", disable=not progress, dynamic_ncols=True):
        runs["policy"].append(run_episode(env, s, policy.act))
        runs["scripted"].append(run_episode(env, s, scripted_twist))
    env.close()
    stats_rng = np.random.default_rng([seed, 1])
    train_a, train_b = policy.spec.vine_seeds
    overlap = sorted(set(vine_seeds) & set(range(train_a, train_b)))
    return {
        "format": FORMAT,
        "policy": policy.record(),
        "vine_seeds": [vine_seeds.start, vine_seeds.stop],
        "unplannable_vines": sorted(env.unplannable),
        "training_vine_seeds": [train_a, train_b],
        "overlap_with_training": len(overlap),
        "episodes": episodes,
        "seed": seed,
        "controllers": {c: _summary(runs[c], stats_rng) for c in CONTROLLERS},
        "paired": _paired(runs["policy"], runs["scripted"], stats_rng),
        "per_episode": {c: [asdict(e) for e in runs[c]] for c in CONTROLLERS},
    }


def _interval(ci) -> str:
    return "" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]"


def table(doc: dict[str, Any]) -> str:
    """The evaluation as a small text table (one row per controller, then the paired differences)."""
    rows = [f"{'':9} {'success':>22} {'time to cut [s]':>22} {'episode [s]':>11} {'peak force [N]':>24} {'damage':>6}"]
    for c in CONTROLLERS:
        m = doc["controllers"][c]
        t = "-" if m["time_to_cut_s"] is None else f"{m['time_to_cut_s']:.2f}{_interval(m['time_to_cut_s_95'])}"
        rows.append(f"{c:9} {m['success_rate']:.2f}{_interval(m['success_rate_95']):>18} {t:>22} "
                    f"{m['episode_time_s']:>11.2f} {m['peak_force_n_mean']:.2f}{_interval(m['peak_force_n_mean_95'])} "
                    f"max {m['peak_force_n_max']:.1f} {m['damage']:>6}")
    p = doc["paired"]
    dt = "-" if p["time_to_cut_s"] is None else f"{p['time_to_cut_s']:+.2f}{_interval(p['time_to_cut_s_95'])}"
    rows.append(f"policy - scripted: success {p['success']:+.2f}{_interval(p['success_95'])}, time to cut {dt} "
                f"({p['time_pairs']} pairs), peak force {p['peak_force_n']:+.2f}{_interval(p['peak_force_n_95'])} N")
    return "\n".join(rows)
