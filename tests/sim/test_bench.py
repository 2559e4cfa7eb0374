"""sim.bench and sim.snapshots run end to end on small settings."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from sim.bench import PARTS, main as bench_main, run, summarize
from sim.snapshots import main as snapshots_main
from sim.world import WorldConfig


def test_bench_times_every_part_for_several_people():
    times = run(2, 3, WorldConfig(max_people=2))
    for part in PARTS + ("total", "cpu"):
        assert times[part].shape == (3,) and (times[part] > 0).all(), part   # every part did work every frame
    np.testing.assert_allclose(times["total"], sum(times[p] for p in PARTS))
    assert (times["total"] > times["render"]).all()


def test_summary_is_median_and_p95_in_milliseconds():
    summary = summarize({"render": np.array([0.001, 0.002, 0.003, 0.010])})
    assert summary["render"]["median_ms"] == pytest.approx(2.5)
    assert summary["render"]["p95_ms"] == pytest.approx(np.percentile([1, 2, 3, 10], 95))


def test_bench_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    bench_main(["--people", "1", "--frames", "2", "--width", "320", "--height", "240", "--out", str(out)])
    report = json.loads(out.read_text())
    assert set(report["runs"]) == {"1"}
    assert "fps" in capsys.readouterr().out


@pytest.mark.slow
def test_snapshots_write_the_readme_images(tmp_path):
    snapshots_main(["--out", str(tmp_path)])
    for name in ("head_indoor.png", "head_outdoor.png", "head_indoor_sensors.png", "third_person.png"):
        img = cv2.imread(str(tmp_path / name))
        assert img is not None and img.std() > 10, name
