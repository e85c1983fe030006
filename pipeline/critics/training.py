"""Fine-tuning the critics with transformers' Trainer (paper §3.2, Table 1).

`train_critic(name, ...)` trains the critic `name` of the registry (pipeline.critics.base.CRITICS):
- C_F (feasibility): one logit, binary cross-entropy, on every synthesized row.
- C_Q (quality): one output, MSE, on the feasible rows only (expert 10, suboptimal 3-9).
- DGAP's critic (dgap): one output, MSE, on every row (0-10): feasibility and quality in one score.

Training packs the rows of one state as scoring does (`pipeline.critics.encoding.encode`); the loss is over all
candidates of the batch (`pipeline.critics.network.CandidatePooledCritic`). The training curves go to files in
dvclive's layout (`training_curves_callback`).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.config import CriticTrainParams
from pipeline.critics.base import kind_spec
from pipeline.critics.encoding import INPUT_FORMAT, PACK_KEYS, check_positions, collate_packs, encode
from pipeline.critics.network import ARCHITECTURE, META_FILE, load_backbone
from pipeline.io import atomic_path
from pipeline.reproducibility import reproducible_torch
from pipeline.text import ACTION_SEP, CRITIC_RENDERING_VERSION

import torch  # after pipeline.critics.encoding

REQUIRED_COLUMNS = ("text", "feasible", "score", "kind", "perturbation")


class CriticDataError(ValueError):
    pass


def check_frame(df: pd.DataFrame, what: str) -> None:
    if not isinstance(df, pd.DataFrame):
        raise CriticDataError(f"{what}: expected a DataFrame, got {type(df).__name__}")
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise CriticDataError(f"{what}: missing column(s) {missing}; has {list(df.columns)}")
    if len(df) == 0:
        raise CriticDataError(f"{what}: no rows")
    if df["text"].isna().any() or not all(isinstance(t, str) for t in df["text"]):
        raise CriticDataError(f"{what}: column 'text' must hold strings only")
    bad = ~df["feasible"].isin([0, 1])
    if bad.any():
        raise CriticDataError(f"{what}: column 'feasible' must be 0/1, found {sorted(set(df['feasible'][bad]))[:5]}")
    score = pd.to_numeric(df["score"], errors="coerce")
    if score.isna().any() or (score < 0).any() or (score > 10).any():
        raise CriticDataError(f"{what}: column 'score' must be numbers in [0, 10]")


def critic_rows(df: pd.DataFrame, kind: str) -> pd.DataFrame:
    """The rows a critic learns from: all of them, or the feasible ones for C_Q (its kind's `rows`)."""
    return df[df["feasible"] == 1] if kind_spec(kind).rows == "feasible" else df


def sample_rows(df: pd.DataFrame, max_rows: int | None, seed: int) -> pd.DataFrame:
    """At most `max_rows` rows, taken as whole states (all rows with the same text before ACTION_SEP) in a
    seeded random order, so that a state's rows stay together in one pack; each kind keeps about its share."""
    if max_rows is None or len(df) <= max_rows:
        return df.reset_index(drop=True)
    state = df["text"].str.partition(ACTION_SEP)[0]
    groups = list(df.groupby(state, sort=True).indices.values())
    order = np.random.default_rng(seed).permutation(len(groups))
    keep, total = [], 0
    for g in order:
        if total + len(groups[g]) > max_rows:
            continue
        keep.extend(groups[g])
        total += len(groups[g])
    return df.iloc[sorted(keep)].reset_index(drop=True)


def labels_for(df: pd.DataFrame, kind: str) -> np.ndarray:
    """The kind's label column: 0/1 for a classifier, else scaled to about [-1, 1] (label_center, label_scale)."""
    spec = kind_spec(kind)
    if spec.loss == "bce":
        return df[spec.label_column].to_numpy(np.float32)
    return ((df[spec.label_column].to_numpy(np.float64) - spec.label_center) / spec.label_scale).astype(np.float32)


def candidate_verb(text: str) -> str:
    """The candidate's first word, lowercased ("" for none): `putin` for "... || action: putin cup(1) sink(2)"."""
    words = text.partition(ACTION_SEP)[2].split(maxsplit=1)
    return words[0].lower() if words else ""


def row_weights(df: pd.DataFrame, kind: str, balance: str) -> np.ndarray | None:
    """Loss weights, mean 1, or None for unweighted. balance="verb" (C_F): for a candidate verb with fewer
    feasible than infeasible rows, its feasible rows are weighted up to the same total as its infeasible ones.

    Only upwards, and only feasible rows: the synthesis draws 3 negatives per state, so `open`, `close` and
    `switchoff` hold 3-10 infeasible rows per feasible one, while online most proposals of a good planner are
    feasible and a rejected right action costs the episode more than a failed step.
    """
    if balance == "none" or kind_spec(kind).loss != "bce":
        return None
    if balance != "verb":
        raise ValueError(f"unknown class_balance {balance!r}; expected 'none' or 'verb'")
    verbs = df["text"].map(candidate_verb)
    feasible = df["feasible"].to_numpy() == 1
    n_feasible = verbs.map(verbs[feasible].value_counts()).fillna(0).to_numpy()
    n_infeasible = verbs.map(verbs[~feasible].value_counts()).fillna(0).to_numpy()
    w = np.where(feasible & (n_infeasible > n_feasible), n_infeasible / np.maximum(n_feasible, 1), 1.0)
    return (w / w.mean()).astype(np.float32)


class CriticCollator:
    """Trainer collator: `collate_packs` with the tokenizer's padding id."""

    def __init__(self, tokenizer):
        self.pad_token_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0

    def __call__(self, packs: list[dict]) -> dict:
        return collate_packs(packs, self.pad_token_id)


def _dataset(
    df: pd.DataFrame,
    kind: str,
    tokenizer,
    max_length: int,
    weights: np.ndarray | None = None,
):
    """One example per pack (`encode`): the rows of one state together, with their labels (and weights)."""
    from datasets import Dataset

    labels = labels_for(df, kind)
    examples = []
    for pack in encode(tokenizer, df["text"].tolist(), max_length):
        ex = {k: pack[k] for k in PACK_KEYS}
        ex["labels"] = [float(labels[i]) for i in pack["rows"]]
        if weights is not None:
            ex["weights"] = [float(weights[i]) for i in pack["rows"]]
        ex["length"] = len(pack["input_ids"])
        examples.append(ex)
    return Dataset.from_list(examples)


def _packs_per_batch(rows_per_batch: int, n_rows: int, n_packs: int) -> int:
    """Packs per batch so that a batch holds about `rows_per_batch` rows on average."""
    return max(1, round(rows_per_batch * n_packs / max(1, n_rows)))


def _compute_metrics(kind: str):
    from pipeline.critics.metric_modules import feasibility_metrics, regression_metrics

    spec = kind_spec(kind)

    def compute(eval_pred):
        out = np.asarray(eval_pred.predictions, dtype=np.float64).reshape(-1)
        y = np.asarray(eval_pred.label_ids, dtype=np.float64).reshape(-1)
        if spec.loss == "bce":
            return feasibility_metrics(y.astype(int), 1.0 / (1.0 + np.exp(-out)))
        center, scale = spec.label_center, spec.label_scale
        return regression_metrics(y * scale + center, out * scale + center)

    return compute


def train_critic(
    kind: str,
    train_df: pd.DataFrame,
    val_df: pd.DataFrame,
    params: CriticTrainParams,
    out_dir: str | Path,
    curves_dir: str | Path | None = None,
) -> dict:
    """Fine-tune one critic; validation loss picks the checkpoint. Writes out_dir atomically; returns the meta.
    The same inputs and packages give the same weights on any machine with the same CPU kernels. With
    `curves_dir`, the training curves go there too (`training_curves_callback`)."""
    with reproducible_torch():
        return _train_critic(kind, train_df, val_df, params, out_dir, curves_dir)


def _curve_name(key: str) -> str | None:
    """dvclive's name for a Trainer log key (loss -> train/loss, eval_f1 -> eval/f1); None for timings, counts,
    the epoch and the end-of-training summary (train_loss, train_runtime, ...)."""
    if key.startswith("eval_"):
        name = key.removeprefix("eval_")
        return None if name in ("runtime", "samples_per_second", "steps_per_second", "n") else f"eval/{name}"
    return f"train/{key}" if key in ("loss", "grad_norm", "learning_rate") else None


def training_curves_callback(curves_dir: str | Path):
    """A Trainer callback writing dvclive's file layout: `curves_dir`/plots/metrics/{train,eval}/<name>.tsv
    (columns step, name; one row per Trainer log at its global step) and `curves_dir`/metrics.json (the last
    values, nested by the name's parts, and the step), which DVC's `plots` and `metrics` read. It writes these
    files only: dvclive's Live opens the DVC repo inside `dvc repro` (DVC then writes under .dvc/tmp) and has no
    public option not to."""
    from transformers import TrainerCallback

    root = Path(curves_dir)
    shutil.rmtree(root / "plots" / "metrics", ignore_errors=True)  # a fresh run's curves only, as dvclive's Live
    (root / "metrics.json").unlink(missing_ok=True)

    class CurvesCallback(TrainerCallback):
        def __init__(self):
            self.last: dict[str, float] = {}
            self.step = 0

        def on_log(self, args, state, control, logs=None, **kwargs):
            self.step = state.global_step
            for key, value in (logs or {}).items():
                name = _curve_name(key)
                if name is None or not isinstance(value, (int, float)) or not math.isfinite(value):
                    continue
                tsv = root / "plots" / "metrics" / f"{name}.tsv"
                tsv.parent.mkdir(parents=True, exist_ok=True)
                metric = name.rsplit("/", 1)[1]
                with tsv.open("a") as f:
                    if f.tell() == 0:
                        f.write(f"step\t{metric}\n")
                    f.write(f"{self.step}\t{float(value)!r}\n")
                self.last[name] = float(value)
            self._write_summary()

        def on_train_end(self, args, state, control, **kwargs):
            self._write_summary()

        def _write_summary(self):
            summary: dict = {}
            for name, value in self.last.items():
                group, metric = name.split("/", 1)
                summary.setdefault(group, {})[metric] = value
            summary["step"] = self.step
            root.mkdir(parents=True, exist_ok=True)
            (root / "metrics.json").write_text(json.dumps(summary, indent=4) + "\n")

    return CurvesCallback()


def _train_critic(
    kind: str,
    train_df: pd.DataFrame,
    val_df: pd.DataFrame,
    params: CriticTrainParams,
    out_dir: str | Path,
    curves_dir: str | Path | None = None,
) -> dict:
    from transformers import Trainer, TrainingArguments, set_seed

    check_frame(train_df, "training data")
    check_frame(val_df, "validation data")
    spec = kind_spec(kind)
    train = sample_rows(critic_rows(train_df, kind), params.max_train_rows, params.seed)
    val = sample_rows(critic_rows(val_df, kind), params.max_val_rows, params.seed)
    if len(train) == 0 or len(val) == 0:
        raise CriticDataError(f"{kind} critic: no usable rows (train {len(train)}, validation {len(val)})")
    if spec.loss == "bce" and train[spec.label_column].nunique() < 2:
        raise CriticDataError(f"{kind} critic: the training rows hold only one class")

    set_seed(params.seed)
    tokenizer, model = load_backbone(params, kind)
    check_positions(model.encoder.config, params.max_length, f"{kind} critic backbone {params.backbone!r}")
    # validation is weighted alike, so the kept checkpoint is the best on the balanced loss
    train_ds, val_ds = (
        _dataset(d, kind, tokenizer, params.max_length, row_weights(d, kind, params.class_balance))
        for d in (train, val)
    )
    n_tokens = int(np.sum(train_ds["length"]))
    if params.frozen_layers:  # the frozen blocks run once here, not at every step (`layer_cache`)
        from pipeline.critics.layer_cache import freeze_lower, with_lower_states

        freeze_lower(model.encoder, params.frozen_layers)
        pad = CriticCollator(tokenizer).pad_token_id
        train_ds, val_ds = (
            with_lower_states(model, d.to_list(), params.frozen_layers, pad) for d in (train_ds, val_ds)
        )
        model.frozen_layers = params.frozen_layers

    out_dir = Path(out_dir)
    with atomic_path(out_dir) as tmp:
        # a batch is packs; params.batch_size counts rows, as before packing
        train_batch = _packs_per_batch(params.batch_size, len(train), len(train_ds))
        eval_batch = _packs_per_batch(max(64, params.batch_size), len(val), len(val_ds))
        steps_per_epoch = math.ceil(len(train_ds) / train_batch)
        total_steps = max(1, math.ceil(steps_per_epoch * params.epochs))
        eval_steps = max(1, min(total_steps, math.ceil(steps_per_epoch / params.evals_per_epoch)))
        args = TrainingArguments(
            output_dir=str(tmp.parent / "checkpoints"),
            learning_rate=params.learning_rate,
            weight_decay=params.weight_decay,
            warmup_steps=params.warmup_ratio,  # transformers 5: a value below 1 is a fraction of the steps
            optim="adamw_torch",
            per_device_train_batch_size=train_batch,
            per_device_eval_batch_size=eval_batch,
            num_train_epochs=params.epochs,
            seed=params.seed,
            data_seed=params.seed,
            eval_strategy="steps",
            eval_steps=eval_steps,
            save_strategy="steps",
            save_steps=eval_steps,
            save_total_limit=1,
            save_only_model=True,
            load_best_model_at_end=True,
            metric_for_best_model="eval_loss",
            greater_is_better=False,
            train_sampling_strategy="group_by_length",  # similar lengths per batch: less padding, faster on CPU
            logging_steps=max(1, eval_steps // 4),
            report_to="none",
            disable_tqdm=True,
            dataloader_num_workers=0,
            dataloader_pin_memory=torch.cuda.is_available(),
            label_names=["labels"],
        )
        model.rows_per_pack = len(train) / len(train_ds)  # row weights have mean 1, so this is unbiased
        trainer = Trainer(
            model=model,
            args=args,
            train_dataset=train_ds,
            eval_dataset=val_ds,
            data_collator=CriticCollator(tokenizer),
            compute_metrics=_compute_metrics(kind),
            callbacks=[training_curves_callback(curves_dir)] if curves_dir is not None else None,
        )
        t0 = time.time()
        trainer.train()
        train_seconds = time.time() - t0
        model.rows_per_pack, model.frozen_layers = None, 0
        val_metrics = _best_eval(trainer)
        tmp.mkdir(parents=True, exist_ok=True)
        model.save(tmp)
        tokenizer.save_pretrained(str(tmp))
        shutil.rmtree(tmp.parent / "checkpoints", ignore_errors=True)
        meta = {
            "kind": kind,
            "output": spec.output,
            "rendering_version": CRITIC_RENDERING_VERSION,
            "input_format": INPUT_FORMAT,
            "architecture": ARCHITECTURE,
            "loss": spec.loss,
            "backbone": params.backbone,
            "num_layers": int(model.encoder.config.num_hidden_layers),
            "frozen_layers": params.frozen_layers,
            "max_length": params.max_length,
            "label_center": spec.label_center,
            "label_scale": spec.label_scale,
            "train_rows": len(train),
            "val_rows": len(val),
            "train_rows_by_kind": {str(k): int(v) for k, v in train["kind"].value_counts().sort_index().items()},
            "mean_tokens": n_tokens / max(1, len(train)),  # per row: a pack's tokens shared by its rows
            "train_packs": len(train_ds),
            "rows_per_pack": round(len(train) / max(1, len(train_ds)), 3),
            "loss_normalization": "sum over the batch's rows / (rows_per_pack x packs in the batch)",
            "packs_per_batch": train_batch,
            "best_checkpoint_step": _best_step(trainer),
            "total_steps": total_steps,
            "val_metrics": val_metrics,
            "torch_threads": torch.get_num_threads(),
            "torch_version": torch.__version__,
            "params": params.model_dump(),
        }
        (tmp / META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    # run facts stay out of the checkpoint, whose bytes DVC hashes: a retrain to the same weights reruns nothing
    return {
        **meta,
        "train_seconds": round(train_seconds, 1),
        "train_examples_per_s": round(len(train) * params.epochs / max(train_seconds, 1e-9), 2),
    }


def _best_eval(trainer) -> dict:
    """The validation metrics of the kept checkpoint (lowest eval loss), without another pass over the data."""
    evals = [h for h in trainer.state.log_history if "eval_loss" in h]
    if not evals:
        return {}
    best = min(evals, key=lambda h: h["eval_loss"])
    keep = {k.removeprefix("eval_"): float(v) for k, v in best.items() if isinstance(v, (int, float)) and v is not None}
    return {k: v for k, v in keep.items() if k not in ("runtime", "samples_per_second", "steps_per_second")}


def _best_step(trainer) -> int | None:
    best = trainer.state.best_model_checkpoint
    try:
        return int(str(best).rsplit("-", 1)[1]) if best else None
    except (IndexError, ValueError):
        return None


def load_critic_data(path: str | Path, what: str = "critic data") -> pd.DataFrame:
    """One synthesized split; a missing, unreadable or malformed file is an error naming it."""
    from pipeline.io import read_parquet

    df = read_parquet(path, what)
    check_frame(df, f"{path}")
    return df
