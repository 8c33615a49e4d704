"""dipr_train (dipr_ros.network.train, dipr_ros.tools.train) when its output cannot be written or
its resume checkpoint is not one: one line naming the file and what was kept or expected."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys

import pytest
import torch

from dipr_ros.io.output_files import OutputError
from dipr_ros.network import checkpoint as ckpt
from dipr_ros.network.datasets import SimulatedPairs
from dipr_ros.network.train import Trainer

from test_network_train import ROOT, TINY, _env, _trainer
from test_output_files import file_size_limit

pytestmark = [pytest.mark.learned, pytest.mark.usefixtures("one_thread")]  # conftest: one torch thread


@pytest.fixture(scope="module")
def data():
    return (
        SimulatedPairs("lidar", 1, seed=11, azimuth_steps=256, baseline=(2.0, 5.0)),
        SimulatedPairs("lidar", 1, seed=12, azimuth_steps=256, baseline=(2.0, 5.0)),
    )


def test_checkpoint_that_cannot_be_written_keeps_the_previous_one(tmp_path, data, monkeypatch):
    """last.pt of epoch 2 does not fit (a file size limit, as a full disk): last.pt and
    train_log.jsonl stay at epoch 1, and the error says so."""
    save, calls = Trainer.save, []

    def save_with_a_full_disk_at_epoch_2(self, name, with_state=True):
        calls.append(name)
        if self.epoch == 2 and name == "last.pt":
            with file_size_limit(4096):
                return save(self, name, with_state)
        return save(self, name, with_state)

    monkeypatch.setattr(Trainer, "save", save_with_a_full_disk_at_epoch_2)
    t = _trainer(tmp_path, data, epochs=3, steps=1)
    with pytest.raises(OutputError) as err:
        t.run()
    assert str(err.value) == (
        f"{tmp_path}/last.pt: cannot write (File too large); its previous "
        f"content is kept; training stopped after epoch 2: "
        f"{tmp_path}/last.pt and train_log.jsonl hold epoch 1 (continue "
        f"with --resume)"
    )
    assert torch.load(tmp_path / "last.pt", weights_only=True)["training_state"]["epoch"] == 1
    log = [json.loads(x) for x in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    assert [e["epoch"] for e in log] == [1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best.pt", "last.pt", "train_log.jsonl"]


def test_checkpoints_are_not_written_through_links(tmp_path, data):
    victim = tmp_path / "outside.pt"
    victim.write_bytes(b"keep me")
    (tmp_path / "run").mkdir()
    os.symlink(victim, tmp_path / "run" / "last.pt.tmp")  # the temporary name of old
    os.symlink(victim, tmp_path / "run" / "train_log.jsonl")
    with pytest.raises(OutputError, match=f"{tmp_path}/run/train_log.jsonl is a symbolic link"):
        _trainer(tmp_path / "run", data, epochs=1, steps=1).run()
    os.unlink(tmp_path / "run" / "train_log.jsonl")
    _trainer(tmp_path / "run", data, epochs=1, steps=1).run()
    assert victim.read_bytes() == b"keep me"
    assert torch.load(tmp_path / "run" / "last.pt", weights_only=True)["training_state"]["epoch"] == 1


@pytest.mark.parametrize(
    "state, message",
    [
        (
            {"scheduler": {}, "epoch": 1},
            "training_state lacks 'optimizer' (expected the 'optimizer', "
            "'scheduler', 'epoch' that dipr_train writes into last.pt); it "
            "cannot resume a run",
        ),
        (
            {"optimizer": {}, "scheduler": {}, "epoch": "1"},
            "training_state 'epoch' is str, expected int (as dipr_train writes into last.pt)",
        ),
        (
            {"optimizer": {"state": {}, "param_groups": []}, "scheduler": {}, "epoch": 1},
            "its training_state does not fit this run's optimizer and schedule (ValueError: loaded state "
            "dict has a different number of parameter groups); resume with the --preset, --network and "
            "--set options the run was started with",
        ),
    ],
)
def test_resume_from_a_checkpoint_without_a_usable_training_state(tmp_path, data, state, message):
    t = _trainer(tmp_path, data, epochs=1, steps=1)
    path = ckpt.save_checkpoint(tmp_path / "last.pt", t.network, {}, state)
    with pytest.raises(ckpt.CheckpointError) as err:
        t.resume(path)
    assert str(err.value) == f"{path}: {message}"


def test_dipr_train_resume_without_optimizer_gives_one_line(tmp_path, data):
    t = _trainer(tmp_path, data, epochs=1, steps=1)
    out = tmp_path / "run"
    res = t.run()
    raw = torch.load(res.last, weights_only=True)
    del raw["training_state"]["optimizer"]
    out.mkdir()
    torch.save(raw, out / "last.pt")
    r = subprocess.run(
        [sys.executable, "-m", "dipr_ros.tools.train", *TINY, "--out", str(out), "--resume"],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr == (
        f"dipr_train: error: {out}/last.pt: training_state lacks 'optimizer' "
        f"(expected the 'optimizer', 'scheduler', 'epoch' that dipr_train writes "
        f"into last.pt); it cannot resume a run\n"
    )


def test_dipr_train_on_a_full_tmpfs(tmp_path):
    """--out on a real full disk (a tmpfs of 64 KiB in a user and mount namespace)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    probe = (
        subprocess.run(
            ["unshare", "-r", "-m", "sh", "-c", f"mount -t tmpfs tmpfs {mnt}"], capture_output=True
        )
        if shutil.which("unshare")
        else None
    )
    if probe is None or probe.returncode != 0:
        pytest.skip("no tmpfs in a user namespace here (unshare -r -m not permitted)")
    out = mnt / "run"
    cmd = (
        f"mount -t tmpfs -o size=64k tmpfs {mnt} && {sys.executable} -m dipr_ros.tools.train "
        f"{shlex.join(TINY)} --out {out}; rc=$?; ls {out}; exit $rc"
    )
    r = subprocess.run(
        ["unshare", "-r", "-m", "sh", "-c", cmd],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
        cwd=ROOT,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert r.stderr == (
        f"dipr_train: error: {out}/last.pt: cannot write (No space left on "
        f"device); nothing was written; training stopped after epoch 1: no "
        f"checkpoint of this run was written\n"
    )
    assert r.stdout.split()[-1] == "train_log.jsonl" and "last.pt" not in r.stdout.split()
