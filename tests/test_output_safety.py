"""Contract tests of output safety: a user's folder survives a refused ``--out``, every bad output path is
one line with exit status 2, vinebench's own folders are replaced, and Ctrl-C / SIGTERM leave no
temporary folder behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vinebench.cli import main
from vinebench.io import MARKER

ROOT = Path(__file__).resolve().parents[1]
SMALL_VINE = ROOT / "assets" / "vines" / "trial_small.json"
VIEW = ROOT / "tests" / "data" / "view"

#: Per command: arguments before ``--out`` that pass every other check (the output check comes first).
FOLDER_COMMANDS: dict[str, list[str]] = {
    "render": ["render", "--seed", "3"],
    "prune": ["prune", "--seed", "3"],
    "trial": ["trial", "--seed", "3"],
    "trials": ["trials", "--seeds", "0:1"],
    "dataset": ["dataset", "--seeds", "0:1"],
    "tune": ["tune", "--trials", "1", "--seeds", "0:1"],
}
FILE_COMMANDS: dict[str, tuple[list[str], str]] = {
    "generate": (["generate", "--seed", "1"], "x.json"),
    "export-mjcf": (["export-mjcf", "--seed", "1"], "x.xml"),
    "train": (["train", "--data", str(VIEW)], "x.pt"),
    "eval-seg": (["eval-seg", "--data", str(VIEW)], "x.json"),
}


def _run(argv: list[str], capsys) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture
def user_dir(tmp_path: Path) -> Path:
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("a user's work\n")
    return d


@pytest.mark.parametrize("command", sorted(FOLDER_COMMANDS))
def test_a_folder_vinebench_did_not_write_is_refused_and_untouched(command, user_dir, capsys):
    rc, err = _run([*FOLDER_COMMANDS[command], "--out", str(user_dir)], capsys)
    assert rc == 2
    line = _one_line(err)
    assert str(user_dir) in line and "--force" in line
    assert sorted(p.name for p in user_dir.iterdir()) == ["notes.txt"]
    assert (user_dir / "notes.txt").read_text() == "a user's work\n"
    assert not [p for p in user_dir.parent.iterdir() if ".tmp-" in p.name or ".partial" in p.name]


@pytest.mark.parametrize("command", sorted(FOLDER_COMMANDS))
def test_an_impossible_output_path_is_one_line(command, capsys):
    rc, err = _run([*FOLDER_COMMANDS[command], "--out", "/proc/vinebench-out"], capsys)
    assert rc == 2 and "/proc" in _one_line(err)


@pytest.mark.parametrize("command", sorted(FILE_COMMANDS))
def test_an_impossible_output_file_is_one_line(command, tmp_path, capsys):
    args, name = FILE_COMMANDS[command]
    rc, err = _run([*args, "--out", f"/proc/{name}"], capsys)
    assert rc == 2 and "/proc" in _one_line(err)
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, err = _run([*args, "--out", str(afile / name)], capsys)
    assert rc == 2 and "is a file, not a folder" in _one_line(err)
    assert afile.read_text() == "x"


@pytest.mark.parametrize("command", ["render", "prune", "trials", "dataset"])
def test_a_parent_that_is_a_file_is_one_line(command, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, err = _run([*FOLDER_COMMANDS[command], "--out", str(afile / "out")], capsys)
    assert rc == 2 and "is a file, not a folder" in _one_line(err)


def test_an_existing_file_as_trials_out_is_one_line(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, err = _run(["trials", "--seeds", "0:1", "--out", str(afile)], capsys)
    assert rc == 2 and "exists and is not a folder" in _one_line(err)
    assert afile.read_text() == "x"


@pytest.mark.parametrize("out", [".", ".."])
def test_the_current_folder_as_out_is_refused_and_leaves_nothing(out, tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    rc, err = _run(["render", "--seed", "1", "--out", out], capsys)
    assert rc == 2 and "current folder" in _one_line(err)
    assert list(work.iterdir()) == [] and [p.name for p in tmp_path.iterdir()] == ["work"]


def test_force_replaces_a_user_folder_and_a_vinebench_folder_needs_no_force(user_dir, capsys):
    args = ["render", "--vine", str(SMALL_VINE), "--width", "160", "--height", "120", "--no-noise"]
    assert main([*args, "--out", str(user_dir), "--force"]) == 0
    names = {p.name for p in user_dir.iterdir()}
    assert "notes.txt" not in names and {"rgb.png", "camera.json", MARKER} <= names
    marker = json.loads((user_dir / MARKER).read_text())
    assert marker["format"] == "vinebench.output/1" and marker["command"] == "render"
    (user_dir / "rgb.png").write_bytes(b"stale")
    assert main([*args, "--out", str(user_dir)]) == 0  # vinebench's own folder: replaced as before
    assert (user_dir / "rgb.png").read_bytes() != b"stale"
    capsys.readouterr()


def test_trials_folder_is_marked_and_resumable_but_a_user_folder_is_not(user_dir, tmp_path, capsys):
    from vinebench.runner import run_trials

    def fake(seed, out, options):
        return {"metrics": {"cut_success_rate": 1.0}}

    out = tmp_path / "run"
    run_trials(range(0, 2), out, fake, progress=False)
    assert (out / MARKER).is_file()
    run_trials(range(0, 3), out, fake, resume=True, progress=False)
    assert sorted(p.name for p in (out / "trials").iterdir()) == ["000000", "000001", "000002"]
    from vinebench.errors import UsageError

    with pytest.raises(UsageError, match="--force"):
        run_trials(range(0, 1), user_dir, fake, progress=False)
    assert (user_dir / "notes.txt").is_file()


def test_eval_seg_on_a_cuda_device_without_cuda_is_one_line(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    rc, err = _run(["eval-seg", "--data", str(VIEW), "--device", "cuda", "--out", str(tmp_path / "s.json")], capsys)
    assert rc == 2 and "--device cuda" in _one_line(err) and "CUDA" in err


def _wait_for(predicate, timeout_s: float) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def _terminate_during(argv: list[str], tmp_path: Path, started) -> subprocess.CompletedProcess:
    """Start ``python -m vinebench argv`` in ``tmp_path``, SIGTERM it once ``started()`` holds."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "vinebench", *argv], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_for(lambda: started() or proc.poll() is not None, 240), "the command did not start"
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.mark.slow
def test_sigterm_during_a_trial_leaves_no_temporary_folder(tmp_path):
    res = _terminate_during(["trial", "--vine", str(SMALL_VINE), "--out", "t"], tmp_path,
                            lambda: any(".t.tmp-" in p.name for p in tmp_path.iterdir()))
    assert res.returncode == 143, res.stderr
    assert "Traceback" not in res.stderr and "terminated" in res.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_sigterm_during_a_dataset_leaves_no_temporary_folder_and_resumes(tmp_path):
    args = ["dataset", "--seeds", "0:3", "--width", "160", "--height", "120", "--out", "ds"]
    partial = tmp_path / ".ds.partial"
    res = _terminate_during(args, tmp_path, lambda: (partial / "ann").is_dir() and any((partial / "ann").iterdir()))
    assert res.returncode == 143, res.stderr
    assert "Traceback" not in res.stderr and "--resume" in res.stderr
    # only the resume store is left (finished views), no temporary folder and no half-written DIR
    assert [p.name for p in tmp_path.iterdir()] == [".ds.partial"]
    res = subprocess.run([sys.executable, "-m", "vinebench", *args, "--resume"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_mujoco_writes_no_log_file_into_the_working_folder(tmp_path):
    """A MuJoCo warning (here: an unstable simulation) goes to the console only, not to MUJOCO_LOG.TXT."""
    code = ("from sim import gl\n"
            "gl.ensure_backend()\n"
            "import mujoco\n"
            "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><freejoint/><geom size=\".1\"/></body>"
            "</worldbody></mujoco>')\n"
            "d = mujoco.MjData(m)\n"
            "d.qpos[0] = float('nan')\n"
            "mujoco.mj_step(m, d)\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "Nan" in res.stdout + res.stderr  # the warning was given
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_a_write_error_names_the_output_and_a_missing_input_keeps_its_own_error(tmp_path):
    from vinebench.errors import UsageError
    from vinebench.io import output_dir

    with pytest.raises(UsageError, match=r"--out .*/o/a: cannot write: is a directory"):
        with output_dir(tmp_path / "o", command="test") as tmp:
            (tmp / "a").mkdir()
            (tmp / "a").write_text("x")  # writing a file where the output has a folder
    with pytest.raises(FileNotFoundError):
        with output_dir(tmp_path / "o", command="test"):
            (tmp_path / "missing-input.json").read_text()  # an input the command reads, not the output
    assert list(tmp_path.iterdir()) == []  # nothing left either way


def test_an_error_that_a_sigterm_raises_inside_library_code_is_the_termination(monkeypatch, capsys):
    """SIGTERM inside third-party C code (numpy calling pycocotools' ``__array__``) can come out as that
    code's own error: it is still exit status 143 with one line, not a traceback; without the signal the
    same error is a bug and propagates."""
    import vinebench.cli as cli
    import vinebench.commands.generate as generate

    def interrupted_inside_a_library(args):
        try:
            cli._terminate(signal.SIGTERM, None)
        except KeyboardInterrupt:
            raise TypeError("__array__() got an unexpected keyword argument 'copy'") from None

    monkeypatch.setattr(generate, "run", interrupted_inside_a_library)
    monkeypatch.setattr(cli, "_SIGTERM_RECEIVED", False)
    assert cli.main(["generate", "--seed", "0", "--out", "x.json"]) == 143
    assert capsys.readouterr().err.strip() == "vinebench generate: terminated"
    monkeypatch.setattr(cli, "_SIGTERM_RECEIVED", False)
    monkeypatch.setattr(generate, "run", lambda args: (_ for _ in ()).throw(TypeError("a bug")))
    with pytest.raises(TypeError, match="a bug"):
        cli.main(["generate", "--seed", "0", "--out", "x.json"])
