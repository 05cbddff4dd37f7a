"""Dependencies point one way: perception/, pruning/ and control/ run without MuJoCo.

They must be usable on a real robot's images and a real arm, so importing every
module of theirs must not pull in ``mujoco`` (checked in a fresh interpreter,
since other tests import MuJoCo in this one).
"""

import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_domain_packages_never_import_mujoco():
    mods = []
    for package in ("perception", "pruning", "control"):
        for info in pkgutil.walk_packages([str(ROOT / package)], prefix=f"{package}."):
            mods.append(info.name)
    assert len(mods) > 10, mods
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        "bad = sorted(k for k in sys.modules if k == 'mujoco' or k.startswith('mujoco.'))\n"
        "print('MUJOCO' if bad else 'CLEAN')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("CLEAN"), f"a domain package imports mujoco: {out.stdout}"


def _lint_imports(cwd: Path, pythonpath: str | None = None) -> subprocess.CompletedProcess:
    import os

    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath
    code = "import sys\nfrom importlinter.cli import lint_imports\nsys.exit(lint_imports(config_filename='pyproject.toml'))\n"
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_import_contracts_hold():
    """pyproject.toml's import-linter contracts: perception, pruning and control import neither sim, vinebench
    nor MuJoCo; vbcommon imports none of ours; sim does not import vinebench."""
    out = _lint_imports(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


def test_import_contracts_catch_pruning_importing_the_simulator(tmp_path):
    """The same contracts on a tree where pruning imports sim: import-linter must fail."""
    for package in ("sim", "perception", "pruning", "control", "vinebench", "vbcommon"):
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "pruning" / "model.py").write_text("from sim import spec  # the violation\n")
    (tmp_path / "sim" / "spec.py").write_text("")
    for module in ("cut_targets", "sim_targets", "sim_execution"):  # modules the contracts name
        (tmp_path / "vinebench" / f"{module}.py").write_text("")
    (tmp_path / "vinebench" / "evaluation").mkdir()
    (tmp_path / "vinebench" / "evaluation" / "__init__.py").write_text("")
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    out = _lint_imports(tmp_path, pythonpath=str(tmp_path))
    assert out.returncode != 0, out.stdout
    assert "pruning.model -> sim.spec" in out.stdout
