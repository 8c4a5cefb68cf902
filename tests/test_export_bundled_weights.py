"""scripts/export_bundled_weights.py: what it reads from a run and from the committed weights."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest
import torch

from acvstereo.train.lineage import Segment, lineage_to_metadata

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture
def export(monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(SCRIPTS))
    module = importlib.import_module("export_bundled_weights")
    monkeypatch.setattr(module, "WEIGHTS_DIR", tmp_path)
    yield module
    sys.modules.pop("export_bundled_weights", None)


def segment(steps: int, data: str) -> Segment:
    return Segment("fine-tuning", steps, 1.5, "Intel Xeon, 2 cores", "bf16", data)


def test_card_curve_reads_both_row_layouts_and_skips_other_tables(export):
    legacy = "| 950 (6400) | 1.300 | 14.00 | 1.600 | 12.00 | nan | nan |"
    current_cells = ["1.200", "13.00", "0.800", "7.00", "1.100", "9.00", "1.500", "10.50", "2.600", "16.00",
                     "nan", "nan"]
    current = "| 8450 | " + " | ".join(current_cells) + " |"
    card = "\n".join(["| total step | header |", "|---:|---:|", legacy, current, "| scene | 1.0 | 2.0 |"])
    points = export.card_curve(card)
    assert set(points) == {6400, 8450}
    assert points[6400] == {"val": {"epe": 1.3, "thres2": 14.0}, "val_motorcycle": {"epe": 1.6, "thres2": 12.0}}
    assert points[8450]["val_kitti"] == {"epe": 1.1, "thres2": 9.0}
    assert "val_synthetic" not in points[8450]  # nan: the set was not validated then


def test_curve_table_round_trips_through_card_curve(export):
    points = {100: {"val": {"epe": 1.25, "thres2": 13.5}, "val_kitti": {"epe": 1.0, "thres2": 8.75}}}
    assert export.card_curve(export.curve_table(points)) == points


def test_latest_records_keep_the_last_record_of_a_redone_step_and_curve_offsets_them(export):
    records = [{"time": 1, "kind": "val", "step": 250, "epe": 2.0, "thres2": 20.0},
               {"time": 2, "kind": "val", "step": 500, "epe": 1.9, "thres2": 19.0},
               {"time": 3, "kind": "val", "step": 250, "epe": 1.5, "thres2": 15.0}]   # after a resume
    latest = export.latest_records(records)
    assert [(r["step"], r["epe"]) for r in latest] == [(250, 1.5), (500, 1.9)]
    assert export.curve(latest, offset=1000, last_step=400) == {1250: {"val": {"epe": 1.5, "thres2": 15.0}}}


def test_starts_without_a_data_mix_take_the_mix_the_last_export_gave_their_step_and_the_config_after(export):
    records = [{"event": "start", "step": 0}, {"kind": "train", "step": 10}, {"event": "start", "step": 2250},
               {"event": "start", "step": 3000}, {"event": "start", "step": 3250},
               {"event": "start", "step": 3300, "data": "logged mix"}]
    exported = [(3000, "old mix"), (3250, "kitti mix")]   # the run's segments of the committed weights
    labelled = export.label_unrecorded_starts(records, exported, "config mix")
    assert [r.get("data") for r in labelled] == ["old mix", None, "old mix", "kitti mix", "config mix", "logged mix"]
    assert "data" not in records[0]  # the run's records are not changed
    assert [r.get("data") for r in export.label_unrecorded_starts(records, [], "config mix")] == \
        ["config mix", None, "config mix", "config mix", "config mix", "logged mix"]


def test_previous_export_is_the_committed_weights_only_where_they_came_from_this_run(export, tmp_path):
    from safetensors.torch import save_file

    inherited = [segment(700, "synthetic"), segment(4750, "real")]
    assert export.previous_export("fast_acvnet", inherited) == []  # nothing committed
    run = [segment(3000, "v3 mix"), segment(250, "kitti mix")]
    committed = {"steps": "3250", "lineage": lineage_to_metadata([*inherited, *run])}
    save_file({"w": torch.zeros(1)}, str(tmp_path / "fast_acvnet.safetensors"), metadata=committed)
    assert export.previous_export("fast_acvnet", inherited) == [(3000, "v3 mix"), (3250, "kitti mix")]
    assert export.previous_export("fast_acvnet", [segment(700, "another start")]) == []
    assert export.previous_export("fast_acvnet", [*inherited, *run]) == []
