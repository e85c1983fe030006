"""Critic speed on this machine -> reports/critic_speed.json (not part of `dvc repro`).

Encoding (always): the packed encoding (`pipeline.critics.encoding.encode`) against the pair encoding it
replaced (one [CLS] state [SEP] candidate [SEP] row per candidate, kept here only for this comparison), on
one freshly initialised critic (untrained head): training rows/s (forward + backward of one batch) and cold
scoring candidates/s at `--per-state` candidates per state, one call per state and in bulk, fp32 and int8.

Trained critics (with --cf/--cq/--dgap and --data): candidates/s for fp32 vs int8 (per-token), batch 1 vs 32,
cold vs cached; and int8's held-out quality beside fp32's on the same rows.

    .venv/bin/python scripts/bench_critics.py --threads 1      # encoding comparison on synthesized rows
    .venv/bin/python scripts/bench_critics.py --cf models/cf --cq models/cq \
        --dgap models/dgap --data data/critic_data/novel_scenes.parquet

Rows for the encoding comparison: --data if given, else rows synthesized from a few episodes of
--episodes (the real rendering), else the test fixtures' rows. Rates are wall-clock; `cpu_s` is recorded
beside them because the 2 cores here are shared, and `load` shows how busy the machine was.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads OpenMP (docs/speed.md)
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

TARGET = 200.0


def _load() -> dict:
    out = {"loadavg_1m": float(os.getloadavg()[0])}
    try:
        out["cpu_pressure_some_avg10"] = float(Path("/proc/pressure/cpu").read_text().split()[1].split("=")[1])
    except (OSError, IndexError, ValueError):
        pass
    return out


def _timed(fn, texts):
    t0, c0 = time.perf_counter(), time.process_time()
    values = fn(texts)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return values, {
        "candidates": len(texts),
        "seconds": round(wall, 4),
        "cpu_s": round(cpu, 4),
        "candidates_per_s": round(len(texts) / max(wall, 1e-9), 1),
    }


def bench_one(path: str, df, speed_rows: int, batch1_rows: int, threads: int | None) -> dict:
    from pipeline.critics.metric_modules import feasibility_metrics, regression_metrics
    from pipeline.critics.scorer import load_critic

    probe = load_critic(path, cache_size=0)
    kind = probe.kind
    method = "p_feasible" if kind == "feasibility" else "score"
    texts = df["text"].tolist()
    speed_texts = texts[:speed_rows]
    res: dict = {
        "kind": kind,
        "path": str(path),
        "backbone": probe.meta.get("backbone"),
        "num_layers": probe.meta.get("num_layers"),
        "speed": {},
        "quality": {},
    }
    values = {}
    for quant in (False, True):
        name = "int8" if quant else "fp32"
        for batch in (1, 32):
            critic = load_critic(path, batch_size=batch, cache_size=0, quantize=quant, num_threads=threads)
            fn = getattr(critic, method)
            fn(speed_texts[:4])  # warm-up: first-call allocations, int8 packing
            rows = speed_texts[:batch1_rows] if batch == 1 else speed_texts
            _, res["speed"][f"{name}_batch{batch}_cold"] = _timed(fn, rows)
            res["speed"][f"{name}_batch{batch}_cold"].update(_load())
        cached = load_critic(path, batch_size=32, quantize=quant, num_threads=threads)
        fn = getattr(cached, method)
        fn(speed_texts)
        _, res["speed"][f"{name}_batch32_cached"] = _timed(fn, speed_texts)
        # quality on the held-out rows, batch 32, no cache
        scorer = load_critic(path, batch_size=32, cache_size=0, quantize=quant, num_threads=threads)
        if kind == "feasibility":
            v = scorer.p_feasible(texts)
            res["quality"][name] = feasibility_metrics(df["feasible"].to_numpy(), v)
        else:
            rows = df[df["feasible"] == 1] if kind == "quality" else df
            v = scorer.score(rows["text"].tolist())
            res["quality"][name] = regression_metrics(rows["score"].to_numpy(np.float64), v)
        values[name] = v
    diff = np.abs(values["int8"] - values["fp32"])
    res["quality"]["int8_vs_fp32"] = {"max_abs_diff": float(diff.max()), "mean_abs_diff": float(diff.mean())}
    if kind == "feasibility":
        res["quality"]["int8_vs_fp32"]["decision_agreement"] = float(
            np.mean((values["int8"] >= 0.5) == (values["fp32"] >= 0.5))
        )
    best = max(res["speed"][k]["candidates_per_s"] for k in ("fp32_batch32_cold", "int8_batch32_cold"))
    res["best_cold_candidates_per_s"] = best
    res["meets_target"] = best >= TARGET
    return res


# ---------------------------------------------------------------------------------------------------------
# Packed vs pair encoding on a fresh critic


def _pair_inputs(tokenizer, texts: list[str], max_length: int):
    """The replaced encoding: (state, candidate) pairs, the state truncated, the candidate's tokens pooled."""
    import torch

    from pipeline.critics.encoding import split_state_action

    states, actions = zip(*(split_state_action(t) for t in texts))
    enc = tokenizer(
        list(states),
        list(actions),
        truncation="longest_first",
        max_length=max_length,
        padding=True,
        return_tensors="pt",
    )
    pool = torch.tensor([[int(s == 1) for s in enc.sequence_ids(i)] for i in range(len(texts))])
    return dict(enc), pool


def _pair_logits(model, enc: dict, pool):
    states = model.encoder(**enc).last_hidden_state
    m = pool.unsqueeze(-1).to(states.dtype)
    return model.head(model.dropout((states * m).sum(1) / m.sum(1).clamp(min=1.0))).squeeze(-1)


def _pair_scorer(model, tokenizer, max_length: int, batch_size: int):
    """Texts -> P(feasible), as the scorer did before packing: sorted by length, `batch_size` rows a pass."""
    import torch

    def score(texts):
        out = np.empty(len(texts))
        order = sorted(range(len(texts)), key=lambda i: len(texts[i]))
        with torch.inference_mode():
            for start in range(0, len(order), batch_size):
                idx = order[start : start + batch_size]
                enc, pool = _pair_inputs(tokenizer, [texts[i] for i in idx], max_length)
                out[idx] = torch.sigmoid(_pair_logits(model, enc, pool)).double().numpy()
        return out

    return score


def _bench_rows(args):
    """(critic rows, where they came from)."""
    import pandas as pd

    from pipeline.critics.training import load_critic_data

    if args.data:
        return load_critic_data(args.data, "critic data"), args.data
    if args.episodes and Path(args.episodes).is_file():
        from pipeline.critics.synthesis import synthesize
        from pipeline.tasks.splits import load_split

        eps = load_split(args.episodes)[: args.episode_count]
        df, _ = synthesize(
            eps,
            "bench",
            None,
            seed=args.seed,
            max_states=args.max_states,
            negatives_per_state=3,
            suboptimal_per_state=2,
            beam_candidates=0,
            progress=False,
        )
        return df, f"synthesized from {len(eps)} episodes of {args.episodes}"
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.critics.critic_fakes import synthetic_frame

    return pd.concat([synthetic_frame(40, args.seed)], ignore_index=True), "tests/critics/critic_fakes.synthetic_frame"


def _states_of(df, per_state: int, n_states: int) -> list[list[str]]:
    """n_states groups of per_state texts that share a state text (cycled if the data holds fewer)."""
    from pipeline.text import ACTION_SEP

    groups = [g for g in df.groupby(df["text"].str.partition(ACTION_SEP)[0], sort=False)["text"]]
    full = [list(g[1])[:per_state] for g in groups if len(g[1]) >= per_state]
    if not full:
        raise SystemExit(f"no state with {per_state} candidates in the data")
    return [full[i % len(full)] for i in range(n_states)]


def _fresh_critic(args, out_dir: Path):
    """A critic from the backbone with an untrained head, saved as a checkpoint the scorer can load."""
    import json

    import torch

    from pipeline.config import CriticTrainParams
    from pipeline.critics.encoding import INPUT_FORMAT
    from pipeline.critics.network import ARCHITECTURE, META_FILE, load_backbone
    from pipeline.text import CRITIC_RENDERING_VERSION

    torch.manual_seed(args.seed)
    params = CriticTrainParams(
        backbone=args.backbone,
        num_layers=args.num_layers,
        frozen_layers=0,
        max_length=args.max_length,
        learning_rate=1e-4,
        weight_decay=0.0,
        warmup_ratio=0.0,
        batch_size=args.train_batch,
        epochs=1.0,
        seed=args.seed,
        max_train_rows=None,
        max_val_rows=None,
        evals_per_epoch=1,
        class_balance="none",
    )
    tokenizer, model = load_backbone(params, "feasibility")
    out_dir.mkdir(parents=True, exist_ok=True)
    model.save(out_dir)
    tokenizer.save_pretrained(str(out_dir))
    meta = {
        "kind": "feasibility",
        "rendering_version": CRITIC_RENDERING_VERSION,
        "input_format": INPUT_FORMAT,
        "architecture": ARCHITECTURE,
        "max_length": args.max_length,
        "backbone": args.backbone,
        "num_layers": int(model.encoder.config.num_hidden_layers),
    }
    (out_dir / META_FILE).write_text(json.dumps(meta))
    return tokenizer, model


def _rate(n: int, wall: float, cpu: float, what: str) -> dict:
    return {what: n, "seconds": round(wall, 4), "cpu_s": round(cpu, 4), f"{what}_per_s": round(n / max(wall, 1e-9), 2)}


def _train_rate(model, make_batch, loss_of, rows: int, steps: int) -> dict:
    model.train()
    loss_of(make_batch()).backward()  # warm-up
    model.zero_grad(set_to_none=True)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        loss_of(make_batch()).backward()  # encoding included, as in the Trainer's collator
        model.zero_grad(set_to_none=True)
    model.eval()
    return _rate(rows * steps, time.perf_counter() - t0, time.process_time() - c0, "rows")


def bench_encoding(args, df, source: str) -> dict:
    """Training rows/s and cold scoring candidates/s, pair encoding ("old") vs packed ("new")."""
    import tempfile

    import torch

    from pipeline.critics.encoding import collate_packs, encode
    from pipeline.critics.quantization import quantize_int8
    from pipeline.critics.scorer import load_critic
    from pipeline.critics.training import labels_for
    from pipeline.text import ACTION_SEP

    res: dict = {
        "setup": {
            "backbone": args.backbone,
            "num_layers": args.num_layers,
            "max_length": args.max_length,
            "head": "untrained (fresh)",
            "rows_from": source,
            "rows": len(df),
            "rows_per_state_in_data": round(len(df) / df["text"].str.partition(ACTION_SEP)[0].nunique(), 3),
        }
    }
    tmp = Path(tempfile.mkdtemp(prefix="bench_critic_"))
    tok, model = _fresh_critic(args, tmp / "critic")
    pad = tok.pad_token_id
    bce = torch.nn.functional.binary_cross_entropy_with_logits

    # training: the same rows, forward + backward, in data order (its states' rows together) and 4 per state
    train = {}
    by_text = df.drop_duplicates("text").set_index("text", drop=False)
    grouped = [t for g in _states_of(df, args.per_state, -(-args.train_batch // args.per_state)) for t in g]
    layouts = {
        "data_order": df.iloc[: args.train_batch].reset_index(drop=True),
        f"{args.per_state}_per_state": by_text.loc[grouped[: args.train_batch]].reset_index(drop=True),
    }
    for name, rows in layouts.items():
        texts, y = rows["text"].tolist(), torch.tensor(labels_for(rows, "feasibility"))

        def packed():
            packs = encode(tok, texts, args.max_length)
            for p in packs:
                p["labels"] = [float(y[i]) for i in p["rows"]]
            return collate_packs(packs, pad)

        entry = {
            "old": _train_rate(
                model,
                lambda: _pair_inputs(tok, texts, args.max_length),
                lambda b: bce(_pair_logits(model, *b), y),
                len(texts),
                args.train_steps,
            ),
            "new": _train_rate(model, packed, lambda b: model(**b)["loss"], len(texts), args.train_steps),
        }
        packs = encode(tok, texts, args.max_length)
        entry["new"]["packs"] = len(packs)
        entry["new"]["tokens"] = sum(len(p["input_ids"]) for p in packs)
        entry["old"]["tokens"] = int(_pair_inputs(tok, texts, args.max_length)[0]["attention_mask"].sum())
        entry["ratio_new_over_old"] = round(entry["new"]["rows_per_s"] / entry["old"]["rows_per_s"], 3)
        train[name] = entry
        print(
            f"train {name}: old {entry['old']['rows_per_s']} rows/s, new {entry['new']['rows_per_s']} rows/s",
            flush=True,
        )
    res["train_forward_backward"] = train

    # cold scoring: one call per state (what an agent step does), and all states' candidates in one call
    groups = _states_of(df, args.per_state, args.score_states)
    flat = [t for g in groups for t in g]
    score = {}
    for quant in (False, True):
        name = "int8" if quant else "fp32"
        old_model = quantize_int8(model) if quant else model
        old = _pair_scorer(old_model.eval(), tok, args.max_length, args.score_batch)
        new = load_critic(tmp / "critic", batch_size=args.score_batch, cache_size=0, quantize=quant).p_feasible
        entry = {}
        for mode in ("per_step", "bulk"):
            for label, fn in (("old", old), ("new", new)):
                fn(groups[0])  # warm-up
                t0, c0 = time.perf_counter(), time.process_time()
                values = [fn(g) for g in groups] if mode == "per_step" else [fn(flat)]
                entry.setdefault(mode, {})[label] = _rate(
                    len(flat), time.perf_counter() - t0, time.process_time() - c0, "candidates"
                )
                entry[mode][label]["_values"] = np.concatenate(values)
            o, n = entry[mode]["old"].pop("_values"), entry[mode]["new"].pop("_values")
            entry[mode]["ratio_new_over_old"] = round(
                entry[mode]["new"]["candidates_per_s"] / entry[mode]["old"]["candidates_per_s"], 3
            )
            entry[mode]["max_abs_diff_p_old_vs_new"] = float(np.abs(o - n).max())  # different encodings
            print(
                f"score {name} {mode}: old {entry[mode]['old']['candidates_per_s']}/s, "
                f"new {entry[mode]['new']['candidates_per_s']}/s",
                flush=True,
            )
        score[name] = entry
    res["score_cold"] = {"candidates_per_state": args.per_state, "states": len(groups), **score}
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cf", help="feasibility critic directory")
    ap.add_argument("--cq", help="quality critic directory")
    ap.add_argument("--dgap", help="DGAP critic directory")
    ap.add_argument("--data", help="critic data parquet (e.g. data/critic_data/novel_scenes.parquet)")
    ap.add_argument("--rows", type=int, default=600, help="held-out rows for the int8-vs-fp32 quality comparison")
    ap.add_argument("--speed-rows", type=int, default=256, help="candidates timed per batch-32 setting")
    ap.add_argument("--batch1-rows", type=int, default=48, help="candidates timed per batch-1 setting")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="reports/critic_speed.json")
    enc = ap.add_argument_group("encoding comparison (fresh critic)")
    enc.add_argument("--no-encoding", action="store_true", help="skip the packed-vs-pair comparison")
    enc.add_argument("--backbone", default="minilm")
    enc.add_argument("--num-layers", type=int, default=3)
    enc.add_argument("--max-length", type=int, default=256)
    enc.add_argument("--episodes", default="data/episodes/validation.parquet", help="episodes to synthesize rows from")
    enc.add_argument("--episode-count", type=int, default=8)
    enc.add_argument("--max-states", type=int, default=80)
    enc.add_argument("--train-batch", type=int, default=16, help="rows per training batch (params.yaml: 16)")
    enc.add_argument("--train-steps", type=int, default=4)
    enc.add_argument("--per-state", type=int, default=4, help="candidates per state when scoring")
    enc.add_argument("--score-states", type=int, default=32)
    enc.add_argument("--score-batch", type=int, default=64, help="scorer batch size (params.yaml: 64)")
    args = ap.parse_args(argv)
    paths = {k: v for k, v in (("cf", args.cf), ("cq", args.cq), ("dgap", args.dgap)) if v}
    if paths and not args.data:
        ap.error("--cf/--cq/--dgap need --data (held-out rows)")
    if not paths and args.no_encoding:
        ap.error("nothing to measure")

    import torch

    from pipeline.io import write_json

    if args.threads:
        torch.set_num_threads(args.threads)
    report = {
        "machine": {
            "cpus": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "processor": platform.processor() or platform.machine(),
            "quantized_engine": torch.backends.quantized.engine,
            **_load(),
        },
    }
    if not args.no_encoding:
        t0 = time.perf_counter()
        rows, source = _bench_rows(args)
        report["encoding"] = bench_encoding(args, rows, source)
        report["encoding"]["bench_seconds"] = round(time.perf_counter() - t0, 1)
    if paths:
        from pipeline.critics.training import load_critic_data

        df = load_critic_data(args.data, "held-out critic data")
        df = df.sample(n=min(args.rows, len(df)), random_state=args.seed).reset_index(drop=True)
        report["data"] = {"path": args.data, "rows": len(df), "mean_chars": float(df["text"].str.len().mean())}
        report["target_candidates_per_s"] = TARGET
        report["critics"] = {}
        for name, path in paths.items():
            t0 = time.perf_counter()
            report["critics"][name] = bench_one(path, df, args.speed_rows, args.batch1_rows, args.threads)
            report["critics"][name]["bench_seconds"] = round(time.perf_counter() - t0, 1)
            c = report["critics"][name]
            print(f"{name}: " + ", ".join(f"{k} {v['candidates_per_s']}/s" for k, v in c["speed"].items()), flush=True)
    report["machine"]["load_at_end"] = _load()
    write_json(report, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
