"""Planner training speed per batch form, written to reports/planner_train_speed.json.

Times `--steps` optimizer steps of the `planner.local` GPT-2 on the train split's demonstrations for each form:
the loss over the output layer at every position (`model(**batch).loss`, as before) or only at the target positions
(`pipeline.planners.local.target_loss`), and random batches or batches drawn from length buckets
(`pipeline.planners.local.length_bucket_batches`), and GPT-2's `gelu_new` against the same activation fused
(`gelu_pytorch_tanh`, the planner's). Also the share of each form's tokens that are padding.

Usage: python scripts/bench_planner_training.py [--steps 60] [--threads 2]"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pipeline.orchestration  # noqa: E402,F401  (first: passive OpenMP waits, as the stages run)
import torch  # noqa: E402
from transformers import GPT2LMHeadModel  # noqa: E402

from pipeline.config import load_params  # noqa: E402
from pipeline.planners.local import (  # noqa: E402
    PromptFormat,
    _collate,
    _encode,
    _gpt2_config,
    build_tokenizer,
    demonstrations,
    length_bucket_batches,
    target_loss,
)
from pipeline.tasks.splits import load_split  # noqa: E402


def padding_share(batches: list[list[dict]]) -> float:
    real = sum(len(b["input_ids"]) for batch in batches for b in batch)
    total = sum(len(batch) * max(len(b["input_ids"]) for b in batch) for batch in batches)
    return 1 - real / total


def time_steps(model, batches, pad_id, loss_fn, lr) -> float:
    opt = torch.optim.AdamW(model.parameters(), lr=lr)
    model.train()
    start = time.perf_counter()
    for batch in batches:
        loss = loss_fn(model, _collate(batch, pad_id))
        loss.backward()
        opt.step()
        opt.zero_grad()
    return (time.perf_counter() - start) / len(batches)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="each variant's median of this many timings")
    ap.add_argument("--out", default="reports/planner_train_speed.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    params = load_params("params.yaml").planner.local
    examples = demonstrations(load_split("data/episodes/train.parquet"), PromptFormat.from_params(params))
    tokenizer = build_tokenizer([e.prompt + " " + e.target for e in examples])
    encoded = [_encode(tokenizer, e, params.max_length) for e in examples]
    rng = random.Random(0)
    order = rng.sample(range(len(encoded)), len(encoded))
    forms = {
        "random": [
            [encoded[i] for i in order[k : k + params.batch_size]] for k in range(0, len(order), params.batch_size)
        ],
        "length_buckets": [
            [encoded[i] for i in b]
            for b in length_bucket_batches([len(e["input_ids"]) for e in encoded], params.batch_size, seed=0)
        ],
    }
    losses = {"all_positions": lambda model, batch: model(**batch).loss, "target_positions": target_loss}
    # (form, loss, activation): gelu_pytorch_tanh is the planner's; gelu_new is GPT-2's, in five tensor ops
    variants = [(f, loss, "gelu_pytorch_tanh") for f in forms for loss in losses]
    variants.append(("random", "target_positions", "gelu_new"))
    times: dict[tuple, list[float]] = {v: [] for v in variants}
    for _ in range(args.repeats):  # interleaved, so that a slow spell of the machine hits every variant
        for form, loss, act in variants:
            config = _gpt2_config(params, tokenizer)
            config.activation_function = act
            torch.manual_seed(0)
            model = GPT2LMHeadModel(config)
            batches = forms[form]
            time_steps(model, batches[:3], tokenizer.pad_token_id, losses[loss], params.learning_rate)  # warm-up
            s = time_steps(
                model, batches[3 : 3 + args.steps], tokenizer.pad_token_id, losses[loss], params.learning_rate
            )
            times[(form, loss, act)].append(s)
            print(form, loss, act, f"{s * 1000:.1f} ms/step", flush=True)
    median = {v: statistics.median(t) for v, t in times.items()}
    out = {"threads": args.threads, "steps": args.steps, "repeats": args.repeats, "examples": len(encoded)}
    out["forms"] = {
        form: {
            "padding_share": round(padding_share(forms[form]), 3),
            **{f"{loss}_s_per_step": round(median[(form, loss, "gelu_pytorch_tanh")], 4) for loss in losses},
        }
        for form in forms
    }
    base = median[("random", "all_positions", "gelu_pytorch_tanh")]
    for form, entry in out["forms"].items():
        entry["speedup_target_positions_vs_random_all_positions"] = round(
            base / median[(form, "target_positions", "gelu_pytorch_tanh")], 2
        )
    fused, plain = (
        median[("random", "target_positions", "gelu_pytorch_tanh")],
        median[("random", "target_positions", "gelu_new")],
    )
    out["activation"] = {"gelu_new_s_per_step": round(plain, 4), "gelu_pytorch_tanh_s_per_step": round(fused, 4)}
    out["activation"]["speedup_fused"] = round(plain / fused, 2)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
