"""acvstereo.train.lineage: the training segments behind a set of weights."""
from __future__ import annotations

import json

import pytest

from acvstereo.train.lineage import (Segment, describe_training_data, lineage_from_metadata,
                                     lineage_to_metadata, read_run_records, run_segments)

INTEL, AMD = "Intel Xeon, 2 cores (AMX512; AMX)", "AMD EPYC, 2 cores (AVX2; no AMX / AVX-512-BF16)"


def start(time, step, hardware, precision="bf16"):
    return {"time": time, "event": "start", "step": step, "hardware": hardware, "precision": precision}


def steps(first_time, first_step, last_step, seconds_per_step=10.0, every=10):
    return [{"time": first_time + (step - first_step) * seconds_per_step, "kind": "train", "step": step}
            for step in range(first_step, last_step + 1, every)]


def test_a_resume_on_other_hardware_is_a_new_segment_and_redone_steps_count_once():
    records = [start(0, 0, INTEL), *steps(10, 10, 120),          # trained to 120, checkpoint at 100
               start(5000, 100, AMD, "fp32"), *steps(5010, 110, 200, seconds_per_step=20)]
    intel, amd = run_segments(records, last_step=200, stage="fine-tuning", data="mix")
    assert (intel.steps, intel.hardware, intel.precision) == (100, INTEL, "bf16")
    assert (amd.steps, amd.hardware, amd.precision) == (100, AMD, "fp32")
    assert intel.hours == pytest.approx(910 / 3600)                  # steps 101-120 were redone: not counted
    assert amd.hours == pytest.approx((10 + 9 * 200) / 3600)
    assert intel.stage == amd.stage == "fine-tuning" and intel.data == "mix"


def test_a_resume_from_an_earlier_checkpoint_supersedes_every_later_step():
    records = [start(0, 0, INTEL), *steps(10, 10, 120), start(2000, 100, INTEL), *steps(2010, 110, 150),
               {**start(3000, 50, INTEL), "data": "other mix"}, *steps(3010, 60, 200)]   # back to step 50
    first, last = run_segments(records, last_step=200, stage="s", data="mix")
    assert (first.steps, first.data, last.steps, last.data) == (50, "mix", 150, "other mix")
    assert first.hours == pytest.approx(410 / 3600)                  # steps 10-50 of the first start only


def test_segments_stop_at_the_exported_step_and_pauses_do_not_count():
    records = [start(0, 0, INTEL), *steps(10, 10, 50), *steps(10_000, 60, 100)]   # a 2.7 h pause
    (segment,) = run_segments(records, last_step=80, stage="s", data="d")
    assert segment.steps == 80
    assert segment.hours == pytest.approx((410 + 200) / 3600)


def test_restarts_on_the_same_hardware_and_precision_merge():
    records = [start(0, 0, AMD), *steps(10, 10, 50), start(700, 50, AMD), *steps(710, 60, 90)]
    (segment,) = run_segments(records, last_step=90, stage="s", data="d")
    assert segment.steps == 90 and segment.hardware == AMD
    assert segment.hours == pytest.approx((410 + 310) / 3600)


def test_a_restart_on_another_data_mix_is_a_new_segment_and_unrecorded_mixes_take_the_given_one():
    records = [start(0, 0, AMD), *steps(10, 10, 50), {**start(700, 50, AMD), "data": "new mix"}, *steps(710, 60, 90)]
    old, new = run_segments(records, last_step=90, stage="s", data="old mix")
    assert (old.steps, old.data, new.steps, new.data) == (50, "old mix", 40, "new mix")
    records.append({**start(1200, 90, AMD), "data": "new mix"})
    records += steps(1210, 100, 120)
    old, new = run_segments(records, last_step=120, stage="s", data="old mix")
    assert (old.steps, new.steps) == (50, 70)                        # the same mix again: one segment


def test_starts_logged_before_start_records_use_the_precision_line_and_the_given_hardware():
    records = [{"time": 0.0, "event": "summary", "text": "training precision: fp32"}, *steps(10, 10, 40),
               {"time": 900.0, "event": "resume", "step": 30},
               {"time": 900.0, "event": "summary", "text": "training precision: fp32"}, *steps(910, 40, 60)]
    (segment,) = run_segments(records, last_step=60, stage="s", data="d", unknown_hardware=AMD)
    assert (segment.steps, segment.hardware, segment.precision) == (60, AMD, "fp32")
    records += [start(2000, 60, INTEL, "bf16"), {"time": 2000.1, "event": "summary", "text": "training precision: bf16"},
                *steps(2010, 70, 100)]
    amd, intel = run_segments(records, last_step=100, stage="s", data="d", unknown_hardware=AMD)
    assert (amd.steps, amd.hardware, intel.steps, intel.hardware, intel.precision) == (60, AMD, 40, INTEL, "bf16")


def test_read_run_records_keeps_every_record_in_order(tmp_path):
    entries = [start(0, 0, AMD), {"time": 1, "kind": "train", "step": 10}, {"time": 2, "event": "resume", "step": 0}]
    (tmp_path / "metrics.jsonl").write_text("\n".join(map(json.dumps, entries)) + "\n\n")
    assert read_run_records(tmp_path) == entries


def test_training_data_mix_is_described_by_share_and_source():
    mix = [{"name": "folder", "root": "../shared/data/real_train", "weight": 0.65},
           {"name": "synthetic", "root": None, "weight": 0.35, "options": {"generator": "v2"}}]
    assert describe_training_data(mix) == "65 % folder ../shared/data/real_train, 35 % synthetic (generator v2)"
    streets = [{"name": "synthetic", "weight": 1.0, "options": {"generator": "v2", "layout": "driving"}}]
    assert describe_training_data(streets) == "100 % synthetic (generator v2, driving layout)"
    glass = [{"name": "synthetic", "weight": 1.0,
              "options": {"generator": "v2", "layout": "driving", "see_through_p": 0.8}}]
    assert describe_training_data(glass) == \
        "100 % synthetic (generator v2, driving layout, see-through windows p=0.8)"
    glass[0]["options"]["reflection_p"] = 0.5
    assert describe_training_data(glass) == \
        "100 % synthetic (generator v2, driving layout, see-through windows p=0.8, reflective vehicles p=0.5)"
    glass[0]["options"] = {"generator": "v2", "layout": "driving", "furniture_p": 0.8}
    assert describe_training_data(glass) == "100 % synthetic (generator v2, driving layout, street furniture p=0.8)"
    glass[0]["options"] = {"generator": "v2", "layout": "driving", "photo_p": 0.5}
    assert describe_training_data(glass) == "100 % synthetic (generator v2, driving layout, photo textures p=0.5)"
    glass[0]["options"]["photo_dir"] = "photos"
    assert describe_training_data(glass) == \
        "100 % synthetic (generator v2, driving layout, photo textures p=0.5 from photos)"
    real = [{"name": "folder", "root": "real", "weight": 1.0, "scale_fits_crop": True, "occlusion_p": 0.5}]
    assert describe_training_data(real) == "100 % folder real + scaled to fill the crop + right-view occlusion p=0.5"
    clutter = [{"name": "synthetic", "weight": 1.0, "options": {"generator": "v2", "lattice_p": 0.25}}]
    assert describe_training_data(clutter) == "100 % synthetic (generator v2, lattices p=0.25)"
    assert describe_training_data([{"name": "synthetic", "weight": None, "options": {}}]) == \
        "100 % synthetic (generator v1)"
    one_frame = [{"name": "folder", "root": "real", "weight": 0.95, "options": {"exclude": ["a"]}},
                 {"name": "folder", "root": "real", "weight": 0.05, "options": {"names": ["kitti15_000000"]}}]
    assert describe_training_data(one_frame) == "95 % folder real, 5 % folder real (kitti15_000000)"
    one_frame[1]["occlusion_p"] = 0.5
    assert describe_training_data(one_frame) == \
        "95 % folder real, 5 % folder real (kitti15_000000) + right-view occlusion p=0.5"


def test_lineage_round_trips_through_safetensors_metadata(tmp_path):
    from safetensors import safe_open
    from safetensors.torch import save_file
    import torch

    lineage = [Segment("pre-training", 700, 0.65, INTEL, "fp32", "100 % synthetic (generator v1)"),
               Segment("fine-tuning", 250, None, AMD, "fp32 + channels-last", "65 % folder x")]
    save_file({"w": torch.zeros(1)}, str(tmp_path / "w.safetensors"), metadata={"lineage": lineage_to_metadata(lineage)})
    with safe_open(str(tmp_path / "w.safetensors"), "pt") as handle:
        assert lineage_from_metadata(handle.metadata()) == lineage
    assert lineage_from_metadata({"steps": "10"}) is None
    with pytest.raises(ValueError, match="malformed lineage"):
        lineage_from_metadata({"lineage": json.dumps([{"stage": "x"}])})
