"""The run log: JSON lines, and dropping the steps a resumed run will redo."""

from __future__ import annotations

import json
import math

import numpy as np

from models_src.train.log import JsonlLog, compact_floats, drop_after, read_log, summary


def _write(path, records):
    log = JsonlLog(path)
    for record in records:
        log.write(record)
    log.close()


def test_records_round_trip_with_a_time(tmp_path):
    _write(tmp_path / "log.jsonl", [{"step": 1, "loss": 0.5}, {"step": 2, "loss": 0.25}])
    records = read_log(tmp_path / "log.jsonl")
    assert [(r["step"], r["loss"]) for r in records] == [(1, 0.5), (2, 0.25)]
    assert all("time" in r for r in records)


def test_drop_after_keeps_the_steps_up_to_the_checkpoint(tmp_path):
    path = tmp_path / "log.jsonl"
    _write(path, [{"step": 1}, {"step": 2}, {"kind": "validation", "step": 2}, {"step": 3}])
    drop_after(path, 2)
    assert [(r["step"], r.get("kind")) for r in read_log(path)] == [(1, None), (2, None),
                                                                   (2, "validation")]


def test_summary_shows_the_main_terms_in_order():
    assert summary({"p": 0.5, "loss": 1.0, "seconds": 3.0}) == "loss 1.0000 p 0.5000"


def test_float32_values_are_written_short_and_read_back_as_the_same_float32(tmp_path):
    term = float(np.float32(0.0327516459))  # what .item() of a float32 loss gives
    assert repr(term) == "0.032751645892858505"
    _write(tmp_path / "log.jsonl", [{"step": 3, "loss": term, "lr": 2e-4, "seconds": 2.7451,
                                     "w": [term, 1.5], "nested": {"p": term}, "ok": True}])
    line = (tmp_path / "log.jsonl").read_text()
    assert '"loss": 0.032751646,' in line
    record = json.loads(line)
    assert np.float32(record["loss"]) == np.float32(term)
    assert record["w"] == [0.032751646, 1.5] and record["nested"] == {"p": 0.032751646}
    # not float32 values: as they were; ints and bools too
    kept = (record["lr"], record["seconds"], record["step"], record["ok"])
    assert kept == (2e-4, 2.7451, 3, True)


def test_compact_floats_keeps_specials_and_every_float32_bit_for_bit():
    assert compact_floats(float("inf")) == float("inf") and math.isnan(compact_floats(float("nan")))
    scales = 10.0 ** np.linspace(-20, 20, 2000)
    values = (np.random.default_rng(0).standard_normal(2000) * scales).astype(np.float32)
    for value in values:
        short = compact_floats(float(value))
        assert np.float32(short) == value
        assert len(repr(short)) <= len(repr(float(value)))
