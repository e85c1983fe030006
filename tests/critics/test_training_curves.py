"""The critics' training curves: a Trainer callback writes dvclive's files, and only those."""

import json

import pandas as pd

from pipeline import reproducibility
from pipeline.critics.training import _curve_name, train_critic
from tests.critics.critic_fakes import synthetic_frame, tiny_backbone, tiny_params


def test_curve_names_follow_dvclive_and_drop_timings():
    assert _curve_name("loss") == "train/loss" and _curve_name("learning_rate") == "train/learning_rate"
    assert _curve_name("eval_loss") == "eval/loss" and _curve_name("eval_spearman") == "eval/spearman"
    for key in ("eval_runtime", "eval_samples_per_second", "eval_n", "epoch", "train_loss", "train_runtime"):
        assert _curve_name(key) is None


def test_training_writes_loss_and_eval_curves_and_nothing_else(tmp_path, monkeypatch):
    backbone = tiny_backbone(tmp_path / "bert")
    repo = tmp_path / "repo"  # a stand-in DVC repo, as inside `dvc repro` (DVC_ROOT set)
    (repo / ".dvc" / "tmp").mkdir(parents=True)
    monkeypatch.chdir(repo)
    monkeypatch.setenv("DVC_ROOT", str(repo))
    monkeypatch.setattr(reproducibility, "TRAIN_THREADS", 1)
    params = tiny_params(backbone, epochs=2.0, evals_per_epoch=2)
    meta = train_critic(
        "quality",
        synthetic_frame(24, 0),
        synthetic_frame(8, 1, "validation"),
        params,
        tmp_path / "cq",
        curves_dir="curves",
    )

    written = {str(p.relative_to(repo)) for p in repo.rglob("*") if p.is_file()}
    assert all(f.startswith("curves/") for f in written), written  # no dvc.yaml, params.yaml, .dvc/tmp signal
    plots = repo / "curves" / "plots" / "metrics"
    assert {"curves/metrics.json", "curves/plots/metrics/train/loss.tsv"} <= written
    assert {f"curves/plots/metrics/eval/{m}.tsv" for m in ("loss", "mse", "spearman")} <= written

    evals = pd.read_csv(plots / "eval" / "loss.tsv", sep="\t")
    assert list(evals.columns) == ["step", "loss"] and len(evals) >= 2
    assert evals["step"].is_monotonic_increasing and evals["step"].max() <= meta["total_steps"]  # Trainer steps
    assert abs(evals["loss"].min() - meta["val_metrics"]["loss"]) < 1e-6  # the kept checkpoint's eval loss
    assert meta["best_checkpoint_step"] in set(evals["step"])
    train = pd.read_csv(plots / "train" / "loss.tsv", sep="\t")
    assert len(train) >= 1 and train["loss"].notna().all()
    summary = json.loads((repo / "curves" / "metrics.json").read_text())
    assert summary["eval"]["loss"] == evals["loss"].iloc[-1] and summary["step"] == meta["total_steps"]
