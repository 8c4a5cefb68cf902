"""scripts/compare_runs.py: the validations of each run's latest start, side by side."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "compare_runs.py"


def _run_folder(root: Path, records: list[dict]) -> Path:
    root.mkdir()
    (root / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (root / "config.yaml").write_text("val_data: [{label: indoor}, {label: kitti}]\n")
    return root


def test_the_table_has_each_runs_latest_start_only(tmp_path):
    main = _run_folder(tmp_path / "main", [
        {"event": "start", "step": 0}, {"kind": "val", "step": 250, "thres2": 9.0},
        {"event": "start", "step": 0}, {"kind": "val", "step": 250, "thres2": 8.0},
        {"kind": "val_kitti", "step": 250, "thres2": 7.5}, {"kind": "train", "step": 260, "thres2": 1.0},
    ])
    arm = _run_folder(tmp_path / "arm", [{"event": "start", "step": 0}, {"kind": "val", "step": 250, "thres2": 7.25}])
    png = tmp_path / "curve.png"
    out = subprocess.run([sys.executable, str(SCRIPT), str(main), str(arm), "--names", "a", "b", "--png", str(png)],
                         check=True, capture_output=True, text=True).stdout.splitlines()
    assert out[0] == "| step | indoor: a | indoor: b | kitti: a | kitti: b |"
    assert out[2] == "| 250 | 8.00 | 7.25 | 7.50 | - |"
    assert png.stat().st_size > 1000
    failed = subprocess.run([sys.executable, str(SCRIPT), str(main), str(tmp_path)], capture_output=True, text=True)
    assert failed.returncode == 2 and "no metrics.jsonl in" in failed.stderr
