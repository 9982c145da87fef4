"""Bad input to ``launch`` gets one clear line naming the file or flag, exit 2, and leaves nothing
behind (no run folder, no process) -- issue 15's table, row by row."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from commgen_swarm.world import launcher

REPO = Path(__file__).resolve().parent.parent
CHECKPOINT = REPO / "checkpoints" / "commgen-default"
LANES = "name: lanes\npolicy: {policy}\n{extra}agents:\n  - {{start: [0, 0], goal: [{goal}, 0]}}\n  - {{start: [0, 3], goal: [5, 3]}}\n"


def _scenario(tmp_path, policy="noncooperative", goal="5", extra="") -> Path:
    p = tmp_path / "s.yaml"
    p.write_text(LANES.format(policy=policy, goal=goal, extra=extra))
    return p


def _launch(capsys, *argv) -> tuple[int, str]:
    with pytest.raises(SystemExit) as info:
        raise SystemExit(launcher.main([str(a) for a in argv]))
    err = capsys.readouterr().err.strip()
    return info.value.code, err


def _one_line_exit_2(capsys, out: Path, *argv, names: str) -> str:
    code, err = _launch(capsys, *argv, "--out", out)
    assert code == 2, err
    assert len(err.splitlines()) == 1 and names in err, err
    assert "Traceback" not in err
    assert not out.exists(), "a failed launch left its run folder behind"
    return err


def _commgen_scenario(tmp_path, ckpt: Path) -> Path:
    return _scenario(tmp_path, policy="commgen", extra=f"checkpoint: {ckpt}\n")


def _copy_checkpoint(tmp_path) -> Path:
    ckpt = tmp_path / "ckpt"
    shutil.copytree(CHECKPOINT, ckpt, ignore=shutil.ignore_patterns("training"))
    return ckpt


def test_a_missing_checkpoint_folder(tmp_path, capsys):
    sc = _commgen_scenario(tmp_path, tmp_path / "nope")
    err = _one_line_exit_2(capsys, tmp_path / "run", sc, names=str(tmp_path / "nope"))
    assert "no such folder" in err


@pytest.mark.parametrize("damage", ["truncated_weights", "no_config", "bad_json", "bad_config"])
def test_a_damaged_checkpoint(tmp_path, capsys, damage):
    ckpt = _copy_checkpoint(tmp_path)
    weights, config = ckpt / "model.safetensors", ckpt / "config.json"
    if damage == "truncated_weights":
        weights.write_bytes(weights.read_bytes()[:1000])
    elif damage == "no_config":
        config.unlink()
    elif damage == "bad_json":
        config.write_text("{ not json")
    else:
        config.write_text('{"model": {"no_such_field": 3}}')
    err = _one_line_exit_2(capsys, tmp_path / "run", _commgen_scenario(tmp_path, ckpt), names=str(ckpt))
    assert ("config.json" in err) if damage == "no_config" else ("cannot be loaded" in err)


def test_a_folder_as_the_scenario(tmp_path, capsys):
    (tmp_path / "dir.yaml").mkdir()
    _one_line_exit_2(capsys, tmp_path / "run", tmp_path / "dir.yaml", names="dir.yaml")


def test_an_unwritable_out_folder(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    code, err = _launch(capsys, _scenario(tmp_path), "--out", blocker / "run")
    assert code == 2 and len(err.splitlines()) == 1 and "--out" in err and str(blocker) in err, err
    assert blocker.is_file()


@pytest.mark.parametrize("goal", [".nan", "1e308", ".inf"])
def test_a_non_finite_or_huge_goal(tmp_path, capsys, goal):
    _one_line_exit_2(capsys, tmp_path / "run", _scenario(tmp_path, goal=goal), names="agents.0.goal")


@pytest.mark.parametrize("flags, names", [(["--timeout", "-1"], "--timeout"), (["--timeout", "nan"], "--timeout"),
                                          (["--connect-viewer", "not-a-url"], "--connect-viewer"),
                                          (["--connect-viewer", "rerun+http://host/proxy"], "port"),
                                          (["--config", "/no/such.json5"], "--config"),
                                          (["--deadline", "-3"], "action_deadline_s"),
                                          (["--radio-bundle-ms", "0"], "radio_bundle_ms"),
                                          (["--radio-bundle-ms", "2", "--listen", "tls/127.0.0.1:47999",
                                            "--remote-agents", "1"], "one host")])
def test_bad_flags(tmp_path, capsys, flags, names):
    _one_line_exit_2(capsys, tmp_path / "run", _scenario(tmp_path), *flags, names=names)


def test_a_bad_zenoh_config_file(tmp_path, capsys):
    cfg = tmp_path / "z.json5"
    cfg.write_text("{ mode: 'nonsense', }")
    _one_line_exit_2(capsys, tmp_path / "run", _scenario(tmp_path), "--config", cfg, names=str(cfg))


def test_a_bad_viewer_url_fails_at_once_from_the_command_line(tmp_path):
    """It used to hang 63 s (the world waited for a recorder that could not start)."""
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "commgen_swarm.world.launcher", str(_scenario(tmp_path)), "--connect-viewer",
                           "not-a-url", "--out", str(tmp_path / "run")], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "--connect-viewer" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert time.monotonic() - t0 < 30 and not (tmp_path / "run").exists()


def test_launch_takes_a_zenoh_config_file(tmp_path):
    """``launch --config FILE``: every router and session of the run starts from the file."""
    cfg = tmp_path / "z.json5"
    cfg.write_text("{ transport: { unicast: { accept_timeout: 12000 } } }")
    proc = subprocess.run([sys.executable, "-m", "commgen_swarm.world.launcher", str(_scenario(tmp_path)), "--config", str(cfg),
                           "--out", str(tmp_path / "run"), "--quiet", "--no-record", "--timeout", "60"],
                          cwd=REPO, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert str(cfg) in (tmp_path / "run" / "run.json").read_text()
