"""python -m sim.motion: build writes loadable recordings and a manifest, sheet writes a PNG."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import pytest

from sim.motion.__main__ import main
from sim.motion.recording import load_recording


def test_build_writes_every_take_and_a_manifest(tmp_path):
    assert main(["build", "--pool", "live", "--out", str(tmp_path), "--takes", "2", "--gestures", "wave,stop",
                 "--participants", "2", "--quiet"]) == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["pool"] == "live" and len(manifest["recordings"]) == 2 * 2 * 2
    for entry in manifest["recordings"]:
        rec = load_recording(tmp_path / entry["path"])
        assert rec.label == entry["label"] and rec.participant == entry["participant"]
    assert (tmp_path / "live01" / "wave_t01.npz").exists()


def test_build_writes_finger_less_held_out_style_takes(tmp_path):
    assert main(["build", "--pool", "heldout", "--out", str(tmp_path), "--takes", "1", "--gestures", "wave",
                 "--participants", "1", "--styles", "held-out", "--hands", "forearm", "--quiet"]) == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["styles"] == "held-out" and manifest["hands"] == "forearm"
    rec = load_recording(tmp_path / manifest["recordings"][0]["path"])
    assert rec.meta["hands"].startswith("posed from the wrist (forearm)")


def test_build_makes_people_slower_or_faster_than_the_pool(tmp_path):
    strokes = {}
    for scale in ("0.6", "1.6"):
        out = tmp_path / scale
        assert main(["build", "--pool", "heldout", "--out", str(out), "--takes", "1", "--gestures", "stop",
                     "--participants", "1", "--tempo-scale", scale, "--quiet"]) == 0
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["tempo_scale"] == float(scale) and manifest["amplitude_scale"] == 1.0
        rec = load_recording(out / manifest["recordings"][0]["path"])
        onset = rec.meta["segments"]["onset"]
        strokes[scale] = onset[1] - onset[0]
    assert strokes["0.6"] / strokes["1.6"] == pytest.approx(1.6 / 0.6, rel=0.02)   # the raise lasts 1 / tempo
    with pytest.raises(SystemExit):
        main(["build", "--pool", "lab", "--out", str(tmp_path / "x"), "--tempo-scale", "9"])


def test_sheet_writes_a_png(tmp_path):
    out = tmp_path / "sheet.png"
    assert main(["sheet", "--out", str(out), "--participants", "2", "--gestures", "salute,phone_call"]) == 0
    image = cv2.imread(str(out))
    assert image is not None and image.shape[0] > 400 and image.shape[1] > 800
    assert image.min() < 100          # something was drawn


def test_bad_arguments_fail_with_a_usage_message(capsys):
    with pytest.raises(SystemExit):
        main(["build", "--pool", "mars", "--out", "x"])
    assert "invalid choice: 'mars'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["build", "--pool", "lab", "--out", "x", "--gestures", "dance"])
    assert "unknown gesture" in capsys.readouterr().err


def test_help_explains_every_subcommand():
    result = subprocess.run([sys.executable, "-m", "sim.motion", "build", "--help"], capture_output=True, text=True, check=True)
    for option in ("--pool", "--out", "--takes", "--gestures", "--fps", "--lead-in", "--tail"):
        assert option in result.stdout
