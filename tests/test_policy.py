"""The learned approach policy's contract (issue 41 part 5): ``train-policy`` for a few hundred steps writes a
policy that ``eval-policy`` and ``trial --approach-policy`` load; checkpoints survive an interrupt and
``--resume`` continues them; a missing ``[rl]`` extra and bad input are one line and exit status 2."""

from __future__ import annotations

import json
import sys
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from vinebench.cli import main  # noqa: E402

VINE = Path(__file__).resolve().parents[1] / "assets" / "vines" / "trial_small.json"
TRAIN = ["train-policy", "--steps", "200", "--vine-seeds", "0:1", "--checkpoint-every", "100", "--quiet"]


@pytest.fixture(scope="module")
def policy(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("policy") / "policy.zip"
    assert main([*TRAIN, "--out", str(out)]) == 0
    return out


def _one_line_exit_2(capsys, code: int, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert "\n" not in err and all(n in err for n in needles), err
    return err


@pytest.mark.slow
def test_train_policy_writes_a_zip_with_its_spec_and_a_checkpoint(policy):
    with zipfile.ZipFile(policy) as z:
        spec = json.loads(z.read("vinebench_policy.json"))
    assert spec["format"] == "vinebench.policy/1" and spec["env_id"] == "vinebench/ApproachCut-v0"
    assert spec["steps"] == 200 and spec["vine_seeds"] == [0, 1] and spec["algo"] == "ppo"
    assert [e[0] for e in spec["obs_layout"]][:2] == ["joint_pos", "joint_vel"]
    state = json.loads((policy.parent / "policy.zip.ckpt" / "state.json").read_text())
    assert state["steps_done"] == 200 and (policy.parent / "policy.zip.ckpt" / "model.zip").is_file()


@pytest.mark.slow
def test_eval_policy_scores_both_controllers_on_the_same_episodes(policy, tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert main(["eval-policy", "--policy", str(policy), "--vine-seeds", "0:1", "--episodes", "2", "--quiet",
                 "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "vinebench.policy_eval/1" and doc["overlap_with_training"] == 1
    for c in ("policy", "scripted"):
        m = doc["controllers"][c]
        assert {"success_rate", "success_rate_95", "time_to_cut_s", "episode_time_s", "peak_force_n_mean",
                "peak_force_n_max", "damage"} <= m.keys()
        assert m["episodes"] == 2 and 0.0 <= m["success_rate_95"][0] <= m["success_rate"] <= m["success_rate_95"][1]
    starts = [[(e["reset_seed"], e["vine_seed"], e["target"]) for e in doc["per_episode"][c]] for c in ("policy", "scripted")]
    assert starts[0] == starts[1]
    assert {"success", "time_to_cut_s", "peak_force_n"} <= doc["paired"].keys()
    assert "policy - scripted" in capsys.readouterr().out


@pytest.mark.slow
def test_trial_with_approach_policy_cuts_and_names_the_policy(policy, tmp_path):
    from vinebench.policy import file_sha256

    out = tmp_path / "t"
    assert main(["trial", "--vine", str(VINE), "--targets", "ground_truth", "--approach-policy", str(policy),
                 "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["approach_policy"]["sha256"] == file_sha256(policy) and res["approach_policy"]["steps"] == 200
    executed = [a for a in res["execution"] if a["status"] == "executed"]
    assert executed and all(a["phase_time_s"]["approach"] > 0 for a in executed)
    assert res["metrics"]["cuts_attempted"] > 0


@pytest.mark.slow
def test_trials_name_the_policy_by_sha256_and_refuse_a_changed_file(policy, tmp_path, monkeypatch):
    from vinebench.errors import UsageError
    from vinebench.policy import file_sha256, policy_of_reference

    seen = {}
    monkeypatch.setattr("vinebench.runner.run_trials", lambda seeds, out, fn, options, **kw: seen.update(options) or {})
    monkeypatch.setattr("vinebench.runner.format_table", lambda summary: "")
    assert main(["trials", "--seeds", "0:1", "--approach-policy", str(policy), "--out", str(tmp_path / "many")]) == 0
    assert seen["approach_policy"] == {"file": str(policy.resolve()), "sha256": file_sha256(policy)}
    assert policy_of_reference(**seen["approach_policy"]).spec.steps == 200
    with pytest.raises(UsageError, match="changed since the run started"):
        policy_of_reference(str(policy.resolve()), "0" * 64)


@pytest.mark.slow
def test_an_interrupted_run_keeps_its_checkpoint_and_resume_finishes_it(tmp_path, monkeypatch, capsys):
    import vinebench.train_policy as tp

    out = tmp_path / "p.zip"
    original = tp.save_checkpoint

    def save_then_interrupt(*args, **kwargs):
        original(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(tp, "save_checkpoint", save_then_interrupt)
    sac = [*TRAIN, "--algo", "sac"]  # off-policy: its replay buffer is checkpointed too
    assert main([*sac, "--out", str(out)]) == 130
    monkeypatch.setattr(tp, "save_checkpoint", original)
    ckpt = tmp_path / "p.zip.ckpt"
    assert not out.exists() and json.loads((ckpt / "state.json").read_text())["steps_done"] == 100
    assert (ckpt / "replay_buffer.pkl").is_file()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary file left
    assert main([*sac, "--steps", "300", "--out", str(out), "--resume"]) == 0
    assert "resumed at 100" in capsys.readouterr().out
    with zipfile.ZipFile(out) as z:
        assert json.loads(z.read("vinebench_policy.json"))["steps"] == 300
    assert json.loads((ckpt / "state.json").read_text())["steps_done"] == 300
    code = main([*TRAIN, "--steps", "400", "--algo", "ppo", "--out", str(out), "--resume"])
    _one_line_exit_2(capsys, code, "--resume", "other options")


@pytest.mark.slow
def test_model_selection_keeps_the_best_checkpoint_on_the_development_vines(tmp_path, capsys):
    out = tmp_path / "p.zip"
    assert main([*TRAIN, "--steps", "300", "--select-on", "60:61", "--select-episodes", "2", "--out", str(out)]) == 0
    best = json.loads((tmp_path / "p.zip.ckpt" / "best.json").read_text())
    assert best["steps"] in (100, 200, 300) and best["vine_seeds"] == [60, 61] and best["episodes"] == 2
    with zipfile.ZipFile(out) as z:
        spec = json.loads(z.read("vinebench_policy.json"))
    assert spec["steps"] == best["steps"] and spec["extra"]["selection"] == best
    assert spec["extra"]["steps_trained"] == 300
    assert f"selected the model at {best['steps']} steps" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["train-policy", "--steps", "10", "--out", "OUT/p.zip"],
    ["eval-policy", "--policy", "OUT/p.zip"],
    ["trial", "--vine", str(VINE), "--approach-policy", "OUT/p.zip", "--out", "OUT/t"],
])
def test_a_missing_rl_extra_is_one_line_naming_the_install_command(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import stable_baselines3 -> ImportError
    (tmp_path / "p.zip").write_bytes(b"")
    code = main([a.replace("OUT", str(tmp_path)) for a in argv])
    _one_line_exit_2(capsys, code, "[rl]", "pip install 'vinebench[rl]'")
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("extra,needle", [
    (["--steps", "0"], "--steps 0"),
    (["--steps", "10", "--env", "vinebench/PruneVine-v0"], "--env"),
    (["--steps", "10", "--vine-seeds", "5:2"], "--vine-seeds"),
    (["--steps", "10", "--out", "x.pt"], ".zip"),
    (["--steps", "10", "--residual", "2"], "--residual"),
    (["--steps", "10", "--resume"], "no checkpoint"),
    (["--steps", "10", "--select-on", "3:3"], "--select-on"),
    (["--steps", "10", "--vine-seeds", "19:20"], "no vine has a plannable cut"),  # vine 19's cuts are all refused
])
def test_bad_train_policy_input_is_one_line_and_exit_2(extra, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["train-policy", "--quiet", "--out", "p.zip", *extra] if "--out" not in extra else ["train-policy", *extra]
    _one_line_exit_2(capsys, main(argv), needle)
    assert not (tmp_path / "p.zip").exists()


def test_an_existing_policy_is_kept_without_resume_or_force(tmp_path, capsys):
    (tmp_path / "p.zip").write_bytes(b"mine")
    _one_line_exit_2(capsys, main(["train-policy", "--steps", "10", "--out", str(tmp_path / "p.zip")]),
                     "exists", "--resume", "--force")
    assert (tmp_path / "p.zip").read_bytes() == b"mine"


@pytest.mark.parametrize("content,needle", [(None, "no such file"), (b"not a zip", "not a policy zip"),
                                            ("plain zip", "not a vinebench policy")])
def test_a_missing_or_bad_policy_file_is_one_line_and_exit_2(content, needle, tmp_path, capsys):
    path = tmp_path / "p.zip"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("data", "{}")
    for argv in (["eval-policy", "--policy", str(path)],
                 ["trial", "--vine", str(VINE), "--approach-policy", str(path), "--out", str(tmp_path / "t")]):
        _one_line_exit_2(capsys, main(argv), needle)
    assert not (tmp_path / "t").exists()
