import json

import pytest

from pipeline.stage_times import markdown, stage_times


def _write(d, stage, seconds):
    (d / f"{stage}.json").write_text(json.dumps({"stage": stage, "wall_seconds": seconds}))


def test_sums_every_stage_and_the_fresh_draw_subset(tmp_path):
    _write(tmp_path, "train_planner", 600)
    _write(tmp_path, "evaluate", 120)
    _write(tmp_path, "report", 60)
    times = stage_times(tmp_path, ["train_planner", "evaluate", "report"])
    assert list(times["stage"]) == ["train_planner", "evaluate", "report"]
    text = markdown(times)
    assert "| **all stages** | **13.0** |" in text
    assert "| **a fresh test draw** | **3.0** |" in text
    assert "| train_planner | 10.0 |  |" in text


def test_a_stage_without_timing_is_named(tmp_path):
    _write(tmp_path, "evaluate", 120)
    with pytest.raises(FileNotFoundError, match="tune"):
        stage_times(tmp_path, ["evaluate", "tune"])


def test_a_timing_file_of_another_stage_is_refused(tmp_path):
    (tmp_path / "tune.json").write_text(json.dumps({"stage": "evaluate", "wall_seconds": 1}))
    with pytest.raises(ValueError, match="not 'tune'"):
        stage_times(tmp_path, ["tune"])
