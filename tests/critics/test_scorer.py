"""Batched, cached scoring; int8; clear errors for missing, corrupt and mismatched checkpoints."""

import json
import shutil
import time

import numpy as np
import pytest

from pipeline.critics.network import META_FILE
from pipeline.critics.scorer import CriticLoadError, FeasibilityScorer, QualityScorer, load_critic
from pipeline.text import RENDERING_VERSION, RenderingMismatch
from tests.critics.critic_fakes import trained_critics


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return trained_critics(tmp_path_factory)


def test_kinds_and_ranges(trained):
    cf, cq, dgap = load_critic(trained["cf"]), load_critic(trained["cq"]), load_critic(trained["dgap"])
    assert isinstance(cf, FeasibilityScorer) and isinstance(cq, QualityScorer) and isinstance(dgap, QualityScorer)
    texts = trained["test"].text.tolist()[:20]
    p = cf.p_feasible(texts)
    assert p.shape == (20,) and ((p >= 0) & (p <= 1)).all()
    s = cq.score(texts)
    assert s.shape == (20,) and np.isfinite(s).all() and -5 < s.mean() < 15
    assert cf.p_feasible([]).shape == (0,)
    with pytest.raises(TypeError):
        cf.p_feasible("one string")


def test_batching_and_order_do_not_change_scores(trained):
    texts = trained["test"].text.tolist()[:40]
    one = load_critic(trained["cq"], batch_size=1, cache_size=0).score(texts)
    many = load_critic(trained["cq"], batch_size=16, cache_size=0).score(texts)
    np.testing.assert_allclose(one, many, atol=1e-4)
    rev = load_critic(trained["cq"], batch_size=16, cache_size=0).score(texts[::-1])
    np.testing.assert_allclose(rev[::-1], many, atol=1e-4)


def test_cache_identical_and_faster(trained):
    cf = load_critic(trained["cf"], batch_size=8)
    texts = trained["test"].text.tolist()[:120]
    t0 = time.perf_counter()
    first = cf.p_feasible(texts)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    again = cf.p_feasible(texts)
    warm = time.perf_counter() - t0
    np.testing.assert_array_equal(first, again)
    assert warm < cold / 5
    assert cf.hits == len(texts) and cf.misses == len(texts)
    mixed = cf.p_feasible(texts[:3] + texts[:3])  # duplicates within one call are scored once
    np.testing.assert_array_equal(mixed, np.concatenate([first[:3], first[:3]]))


def test_cache_is_bounded(trained):
    cf = load_critic(trained["cf"], cache_size=5)
    cf.p_feasible(trained["test"].text.tolist()[:12])
    assert len(cf._cache) == 5


def test_int8_close_to_fp32(trained):
    texts = trained["test"].text.tolist()[:60]
    fp = load_critic(trained["cf"]).p_feasible(texts)
    q = load_critic(trained["cf"], quantize=True)
    assert q.quantized
    assert np.mean((q.p_feasible(texts) >= 0.5) == (fp >= 0.5)) > 0.9


def _copy(src, tmp_path):
    dst = tmp_path / "critic"
    shutil.copytree(src, dst)
    return dst


def test_missing_checkpoint_dir(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_critic(tmp_path / "nowhere")


def test_missing_meta(trained, tmp_path):
    d = _copy(trained["cf"], tmp_path)
    (d / META_FILE).unlink()
    with pytest.raises(FileNotFoundError, match=META_FILE):
        load_critic(d)


def test_corrupt_meta(trained, tmp_path):
    d = _copy(trained["cf"], tmp_path)
    (d / META_FILE).write_text("{not json")
    with pytest.raises(CriticLoadError, match=META_FILE):
        load_critic(d)


def test_missing_weights(trained, tmp_path):
    d = _copy(trained["cf"], tmp_path)
    (d / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="model.safetensors"):
        load_critic(d)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "header"])
def test_corrupt_weights(trained, tmp_path, damage):
    d = _copy(trained["cf"], tmp_path)
    w = d / "model.safetensors"
    data = w.read_bytes()
    if damage == "truncate":
        w.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        w.write_bytes(b"\x00" * 64)
    else:
        w.write_bytes(data[:8] + b"{" * 16 + data[24:])
    with pytest.raises(CriticLoadError, match="model.safetensors"):
        load_critic(d)


def test_missing_or_corrupt_head(trained, tmp_path):
    from pipeline.critics.network import HEAD_FILE

    d = _copy(trained["cf"], tmp_path)
    (d / HEAD_FILE).write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{}")
    with pytest.raises(CriticLoadError, match=HEAD_FILE):
        load_critic(d)
    (d / HEAD_FILE).unlink()
    with pytest.raises(FileNotFoundError, match=HEAD_FILE):
        load_critic(d)


def test_architecture_mismatch(trained, tmp_path):
    d = _copy(trained["cf"], tmp_path)
    meta = json.loads((d / META_FILE).read_text())
    del meta["architecture"]  # e.g. a checkpoint from before candidate pooling
    (d / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(CriticLoadError, match="architecture"):
        load_critic(d)


def test_corrupt_config(trained, tmp_path):
    d = _copy(trained["cf"], tmp_path)
    (d / "config.json").write_text("{")
    with pytest.raises(CriticLoadError, match="config.json"):
        load_critic(d)


def test_rendering_mismatch(trained, tmp_path):
    d = _copy(trained["cq"], tmp_path)
    meta = json.loads((d / META_FILE).read_text())
    meta["rendering_version"] = "ddcg-text-v0"
    (d / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(RenderingMismatch, match="ddcg-text-v0"):
        load_critic(d)
    del meta["rendering_version"]
    (d / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(RenderingMismatch):
        load_critic(d)
    meta["rendering_version"] = RENDERING_VERSION  # the planner's text, without the candidate's "now:" part
    (d / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(RenderingMismatch, match="candidate-now"):
        load_critic(d)


def test_input_format_mismatch(trained, tmp_path):
    d = _copy(trained["cf"], tmp_path)
    meta = json.loads((d / META_FILE).read_text())
    meta["input_format"] = "state-action-pair/compact-ids-v2"  # a checkpoint from before packing
    (d / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(RenderingMismatch, match=r"'state-action-pair/compact-ids-v2'.*`dvc repro train_critic@cf`"):
        load_critic(d)
    d = _copy(trained["cq"], tmp_path / "q")
    meta = json.loads((d / META_FILE).read_text())
    meta["input_format"] = "plain-v0"
    (d / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(RenderingMismatch, match=r"'plain-v0'.*`dvc repro train_critic@cq`"):
        load_critic(d)


def test_bench_script_writes_report(trained, tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "bench_critics", Path(__file__).resolve().parents[2] / "scripts" / "bench_critics.py"
    )
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    data = tmp_path / "heldout.parquet"
    trained["test"].to_parquet(data)
    out = tmp_path / "speed.json"
    assert (
        bench.main(
            [
                "--cf",
                str(trained["cf"]),
                "--cq",
                str(trained["cq"]),
                "--data",
                str(data),
                "--rows",
                "40",
                "--speed-rows",
                "32",
                "--batch1-rows",
                "4",
                "--no-encoding",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    report = json.loads(out.read_text())
    cf = report["critics"]["cf"]
    assert set(cf["speed"]) == {
        f"{q}_{b}" for q in ("fp32", "int8") for b in ("batch1_cold", "batch32_cold", "batch32_cached")
    }
    assert all(v["candidates_per_s"] > 0 for v in cf["speed"].values())
    assert {"fp32", "int8", "int8_vs_fp32"} <= set(cf["quality"]) and "spearman" in report["critics"]["cq"]["quality"][
        "int8"
    ]


def test_bench_script_compares_packed_with_pair_encoding(trained, tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "bench_critics", Path(__file__).resolve().parents[2] / "scripts" / "bench_critics.py"
    )
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    data = tmp_path / "rows.parquet"
    trained["test"].to_parquet(data)
    out = tmp_path / "speed.json"
    args = ["--data", str(data), "--backbone", str(trained["backbone"]), "--num-layers", "2", "--max-length", "96"]
    args += ["--train-batch", "8", "--train-steps", "1", "--score-states", "3", "--out", str(out)]
    assert bench.main(args) == 0
    enc = json.loads(out.read_text())["encoding"]
    assert "critics" not in json.loads(out.read_text())
    for layout in ("data_order", "4_per_state"):
        t = enc["train_forward_backward"][layout]
        assert t["old"]["rows"] == t["new"]["rows"] == 8 and t["ratio_new_over_old"] > 0
        assert t["new"]["packs"] < 8
    for q in ("fp32", "int8"):
        for mode in ("per_step", "bulk"):
            e = enc["score_cold"][q][mode]
            assert e["old"]["candidates"] == e["new"]["candidates"] == 12 and e["ratio_new_over_old"] > 0
