"""A learned approach policy for ``vinebench/ApproachCut-v0``: its file, observation and action mapping.

A policy file is a stable-baselines3 zip (``model.save``) that also holds ``vinebench_policy.json``
(:class:`PolicySpec`: the environment id and options, the training vines, the algorithm, the steps,
the seed and the observation layout), so ``eval-policy`` and ``trial --approach-policy`` rebuild the
exact environment and mapping. stable-baselines3 reads only the zip's own members and ignores that one.

The network sees a flat vector (:func:`flatten_obs`, layout :data:`OBS_LAYOUT`) and outputs an action
in [-1, 1]^6. With ``residual`` r > 0 the environment's twist is the scripted approach's
(:func:`vinebench.envs.scripted.scripted_twist`) plus r times that output, clipped to [-1, 1]; with 0 the
output is the twist itself.
"""

from __future__ import annotations

import functools
import hashlib
import json
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vinebench.errors import UsageError

FORMAT = "vinebench.policy/1"
#: The member of the policy zip that holds :class:`PolicySpec`.
SPEC_MEMBER = "vinebench_policy.json"
#: Environments a policy can be trained on.
ENV_IDS = ("vinebench/ApproachCut-v0",)
ALGOS = ("sac", "ppo")
INSTALL_HINT = "pip install 'vinebench[rl]'"

#: The flat observation: (key, first, last index + 1, scale) per slice of the Dict observation, in order.
#: Scales bring each part near [-1, 1]: joint speeds [rad/s] / 4; goal positions in the tool frame [m]
#: x 20 (5 cm -> 1). The tool's world position is left out (where the row lies says nothing about the
#: approach); its orientation stays (the action is a world-frame twist).
OBS_LAYOUT: tuple[tuple[str, int, int, float], ...] = (
    ("joint_pos", 0, 7, 1.0),
    ("joint_vel", 0, 7, 0.25),
    ("tool_pose", 3, 7, 1.0),
    ("target_in_tool", 0, 3, 20.0),
    ("target_in_tool", 3, 7, 1.0),
    ("pre_cut_in_tool", 0, 3, 20.0),
    ("pre_cut_in_tool", 3, 7, 1.0),
    ("phase", 0, 1, 1.0),
)


def require_sb3():
    """The ``stable_baselines3`` module, or one line (exit status 2) naming the install command."""
    try:
        import stable_baselines3
    except ImportError:
        raise UsageError(f"needs the [rl] extra (stable-baselines3): {INSTALL_HINT}") from None
    return stable_baselines3


def flatten_obs(obs: dict[str, np.ndarray], layout=OBS_LAYOUT) -> np.ndarray:
    """The network's input: the slices of ``layout`` of an ApproachCut-v0 observation, scaled, as float32."""
    return np.concatenate([np.asarray(obs[k], np.float64)[a:b] * s for k, a, b, s in layout]).astype(np.float32)


def env_action(obs: dict[str, np.ndarray], output: np.ndarray, residual: float) -> np.ndarray:
    """The environment's normalized twist for the network's ``output`` in [-1, 1]^6 (module docstring)."""
    out = np.clip(np.asarray(output, np.float64), -1.0, 1.0)
    if residual > 0.0:
        from vinebench.envs.scripted import scripted_twist

        out = np.clip(scripted_twist(obs) + residual * out, -1.0, 1.0)
    return out.astype(np.float32)


@dataclass(frozen=True)
class PolicySpec:
    """What a policy was trained on and how it maps observations to actions (saved in the policy zip).

    ``vine_seeds``: (A, B), the small generated vines of seeds A to B-1; ``steps``: environment steps
    trained; ``seed``: the training run's seed; ``residual`` [-]: scale of the learned correction on the
    scripted twist (0: the network's output is the twist)."""

    env_id: str
    env_kwargs: dict[str, Any]
    vine_seeds: tuple[int, int]
    algo: str
    steps: int
    seed: int
    residual: float
    obs_layout: tuple[tuple[str, int, int, float], ...] = OBS_LAYOUT
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["vine_seeds"], d["obs_layout"] = list(self.vine_seeds), [list(e) for e in self.obs_layout]
        return {"format": FORMAT, **d}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str) -> "PolicySpec":
        if d.get("format") != FORMAT:
            raise UsageError(f"{where}: format {d.get('format')!r}, expected {FORMAT}")
        try:
            spec = cls(str(d["env_id"]), dict(d["env_kwargs"]), (int(d["vine_seeds"][0]), int(d["vine_seeds"][1])),
                       str(d["algo"]), int(d["steps"]), int(d["seed"]), float(d["residual"]),
                       tuple((str(k), int(a), int(b), float(s)) for k, a, b, s in d["obs_layout"]),
                       dict(d.get("extra", {})))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise UsageError(f"{where}: {SPEC_MEMBER} is incomplete ({type(exc).__name__}: {exc})") from None
        if spec.algo not in ALGOS or spec.env_id not in ENV_IDS:
            raise UsageError(f"{where}: algorithm {spec.algo!r} on {spec.env_id!r} is not one vinebench trains")
        return spec

    def with_steps(self, steps: int) -> "PolicySpec":
        return PolicySpec(self.env_id, self.env_kwargs, self.vine_seeds, self.algo, steps, self.seed, self.residual,
                          self.obs_layout, self.extra)


class FlatApproach(gym.Wrapper):
    """ApproachCut-v0 (or :class:`vinebench.envs.many_vines.ManyVines`) as the network sees it: a flat
    observation (:func:`flatten_obs`) and the action of :func:`env_action`."""

    def __init__(self, env: gym.Env, spec: PolicySpec) -> None:
        super().__init__(env)
        self.policy_spec = spec
        n = len(flatten_obs(env.observation_space.sample(), spec.obs_layout))
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, env.action_space.shape, np.float32)
        self.last_obs: dict[str, np.ndarray] | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.last_obs = obs
        return flatten_obs(obs, self.policy_spec.obs_layout), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(env_action(self.last_obs, action, self.policy_spec.residual))
        self.last_obs = obs
        return flatten_obs(obs, self.policy_spec.obs_layout), reward, terminated, truncated, info


def make_env(spec: PolicySpec, vine_seeds: range) -> FlatApproach:
    """The training (or evaluation) environment: episodes on the vines of ``vine_seeds``."""
    from vinebench.envs.approach_cut import NoPlannableCut
    from vinebench.envs.many_vines import ManyVines

    try:
        return FlatApproach(ManyVines(vine_seeds, spec.env_kwargs), spec)
    except NoPlannableCut as exc:
        raise UsageError(f"--vine-seeds {vine_seeds.start}:{vine_seeds.stop}: {exc}") from None


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_spec(path: Path, option: str = "--policy") -> PolicySpec:
    """The :class:`PolicySpec` in a policy zip; a missing file or a bad zip is one line (UsageError)."""
    path = Path(path)
    where = f"{option} {path}"
    if not path.is_file():
        raise UsageError(f"{where}: no such file (train one with vinebench train-policy)")
    try:
        with zipfile.ZipFile(path) as z:
            if SPEC_MEMBER not in z.namelist():
                raise UsageError(f"{where}: not a vinebench policy (no {SPEC_MEMBER}; train one with vinebench train-policy)")
            data = json.loads(z.read(SPEC_MEMBER))
    except (zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{where}: not a policy zip ({exc})") from None
    if not isinstance(data, dict):
        raise UsageError(f"{where}: {SPEC_MEMBER} is not a JSON object")
    return PolicySpec.from_json(data, where)


def add_spec(zip_path: Path, spec: PolicySpec) -> None:
    """Write ``spec`` into the stable-baselines3 zip ``zip_path`` (in place; the caller writes it atomically)."""
    with zipfile.ZipFile(zip_path, "a") as z:
        z.writestr(SPEC_MEMBER, json.dumps(spec.to_json(), indent=1))


@dataclass
class LoadedPolicy:
    """A policy file loaded for acting: ``act(obs)`` maps an ApproachCut-v0 observation to its twist."""

    path: Path
    spec: PolicySpec
    model: Any  # a stable_baselines3 algorithm
    sha256: str

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The deterministic (mean) action's twist for ``obs``."""
        out, _ = self.model.predict(flatten_obs(obs, self.spec.obs_layout), deterministic=True)
        return env_action(obs, out, self.spec.residual)

    def record(self) -> dict[str, Any]:
        """What a results file says about the policy (results.json's ``approach_policy``)."""
        return {**self.reference(), "algo": self.spec.algo, "steps": self.spec.steps, "residual": self.spec.residual,
                "env_id": self.spec.env_id}

    def reference(self) -> dict[str, str]:
        """The file (absolute) and its sha256: how a trials run's options.json names the policy."""
        return {"file": str(self.path.resolve()), "sha256": self.sha256}


def load_policy(path: Path, option: str = "--policy") -> LoadedPolicy:
    """Load a policy zip written by ``vinebench train-policy`` (one line, exit status 2, when it cannot be)."""
    require_sb3()
    spec = read_spec(path, option)
    from vinebench.train_policy import algo_class

    try:
        model = algo_class(spec.algo).load(str(path), device="cpu")
    except (ValueError, KeyError, RuntimeError, zipfile.BadZipFile, OSError) as exc:
        raise UsageError(f"{option} {path}: cannot load the {spec.algo} model ({type(exc).__name__}: {exc})") from None
    return LoadedPolicy(Path(path), spec, model, file_sha256(Path(path)))


@functools.lru_cache(maxsize=4)
def policy_of_reference(file: str, sha256: str) -> LoadedPolicy:
    """The policy an options.json names (loaded once per process); a file changed since is refused."""
    policy = load_policy(Path(file), "approach_policy")
    if policy.sha256 != sha256:
        raise UsageError(f"approach_policy {file}: the file changed since the run started (sha256 {policy.sha256[:12]}, "
                         f"expected {sha256[:12]}); restore it or start a new run")
    return policy
