"""``python -m sg.hardware.deploy --dry-run`` as a real process, signalled while the (dry-run) G1 walks.

No DDS needed: the dry-run link logs every SDK call, so the log shows the Moves of the approach and
the StopMove that SIGTERM / SIGINT must send before the run folder is written. Over real DDS, against
the simulated G1, the same signals are tested in ``tests/sim/test_dds_faults.py``.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("onnxruntime")

REPO = Path(__file__).resolve().parents[3]


def _run_until_walking_then(sig: int, inputs: dict, tmp_path: Path) -> tuple[int, str, Path, float]:
    out, log_path = tmp_path / "runs", tmp_path / "deploy.log"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(inputs["site"]), str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    cmd = [sys.executable, "-m", "sg.hardware.deploy", "--camera", str(inputs["video"]), "--det-model", str(inputs["yolo"]),
           "--pose-model", str(inputs["rtmw"]), "--checkpoint", str(inputs["checkpoint"]), "--out", str(out),
           "--dry-run", "--no-progress", "--cpu", "--threads", "1"]
    w0 = time.monotonic()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            deadline = time.monotonic() + 90.0
            while "dry-run move(" not in log_path.read_text(errors="replace"):
                assert proc.poll() is None, f"deploy exited ({proc.returncode}) before walking:\n{log_path.read_text()[-3000:]}"
                assert time.monotonic() < deadline, "deploy never walked the dry-run robot"
                time.sleep(0.05)
            time.sleep(0.3)
            assert proc.poll() is None, "deploy ended before the signal (video too short)"
            proc.send_signal(sig)
            rc = proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    return rc, log_path.read_text(errors="replace"), out, time.monotonic() - w0


def _check(sig: int, rc: int, text: str, out: Path) -> None:
    assert rc == 0, f"deploy exited {rc} after {signal.Signals(sig).name}:\n{text[-3000:]}"
    lines = [ln for ln in text.splitlines() if "CMC" not in ln]
    (interrupted,) = [k for k, ln in enumerate(lines) if "interrupted: stopping the robot" in ln]
    moves = [k for k, ln in enumerate(lines) if "dry-run move(" in ln]
    stops = [k for k, ln in enumerate(lines) if "dry-run stop_move()" in ln]
    assert moves and moves[0] < interrupted                     # it was walking when the signal came
    assert any(k > interrupted for k in stops)                  # StopMove after the signal ...
    assert all(k < interrupted for k in moves)                  # ... and no Move after it
    (folder,) = list(out.iterdir())
    for name in ("config.json", "commands.csv", "frames.csv", "summary.json", "report.md"):
        assert (folder / name).is_file(), name
    assert json.loads((folder / "summary.json").read_text())["dry_run"] is True
    with open(folder / "commands.csv") as f:
        assert [r["behavior"] for r in csv.DictReader(f)][:1] == ["approach"]


@pytest.mark.parametrize("sig", [pytest.param(signal.SIGTERM, id="SIGTERM"),
                                 pytest.param(signal.SIGINT, id="SIGINT", marks=pytest.mark.slow)])
def test_signal_while_walking_sends_stopmove_and_writes_the_run(walking_deploy_inputs, tmp_path, sig):
    rc, text, out, wall = _run_until_walking_then(sig, walking_deploy_inputs, tmp_path)
    print(f"\ndeploy --dry-run {signal.Signals(sig).name}: rc {rc}, whole run {wall:.1f} s")
    _check(sig, rc, text, out)
