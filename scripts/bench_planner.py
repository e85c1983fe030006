"""Local planner speed and next-action accuracy, written to reports/planner_speed.json.

Speed: proposals/s single (greedy, beam) and batched. Accuracy: on the expert steps of
`--accuracy-episodes` episodes of validation and each test split (evenly spaced, as the evaluation takes them),
how often the greedy proposal is the expert's action (`top1`) and how often the expert's action is among the k
beam candidates that DDCG's critics choose from (`in_top4`, `in_top8`: `--widths`), both per expert verb too.

With `--baseline DIR` a second checkpoint is measured in the same run (before/after). With
`--own-state-episodes N`, per split, on the states of the planner's own LID rollouts: the expert's next action as
its top proposal and among its top 4, and its top-1 proposals that are infeasible or poor
(`pipeline.agents.visits.own_state_metrics`).

Usage: python scripts/bench_planner.py [--model models/planner] [--baseline DIR] [--own-state-episodes 30]"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pipeline.orchestration  # noqa: E402,F401  (first: passive OpenMP waits, as the stages run)
import torch  # noqa: E402

from pipeline.evaluation.flow import spread  # noqa: E402
from pipeline.planners.base import PlannerContext  # noqa: E402
from pipeline.config import load_params  # noqa: E402
from pipeline.agents.visits import own_state_metrics  # noqa: E402
from pipeline.planners.local import LocalPlanner, policy_prompt  # noqa: E402
from pipeline.tasks.replay import expert_steps  # noqa: E402
from pipeline.tasks.splits import TEST_SPLITS, load_split  # noqa: E402
from pipeline.text import short_action  # noqa: E402


def contexts(path: str, n: int) -> list[PlannerContext]:
    out = []
    for ep in load_split(path):
        for step in expert_steps(ep, include_final=False):
            out.append(PlannerContext(ep.goal, ep.goal_text, step.observation, step.history, [], ep.goal_classes()))
            if len(out) >= n:
                return out
    return out


def next_action_accuracy(planner: LocalPlanner, path: Path, n_episodes: int, widths: tuple[int, ...] = (4,)) -> dict:
    ctxs, targets = [], []
    for ep in spread(load_split(path), n_episodes):
        for step in expert_steps(ep):
            ctxs.append(PlannerContext(ep.goal, ep.goal_text, step.observation, step.history, [], ep.goal_classes()))
            targets.append(short_action(step.action) if step.action else "done")
    greedy = [c.text for i in range(0, len(ctxs), 16) for c in planner.propose_batch(ctxs[i : i + 16])]
    by_verb: dict[str, list[int]] = {}
    for g, t in zip(greedy, targets):
        by_verb.setdefault(t.split()[0], []).append(int(g == t))
    out = {
        "steps": len(targets),
        "top1": round(sum(g == t for g, t in zip(greedy, targets)) / len(targets), 3),
        "top1_by_verb": {v: {"top1": round(sum(x) / len(x), 3), "n": len(x)} for v, x in sorted(by_verb.items())},
    }
    for k in widths:  # is the expert's action among the k candidates the critics would choose from?
        top = [[c.text for c in planner.propose(ctx, k)] for ctx in ctxs]
        in_by_verb: dict[str, list[int]] = {}
        for c, t in zip(top, targets):
            in_by_verb.setdefault(t.split()[0], []).append(int(t in c))
        out[f"in_top{k}"] = round(sum(t in c for c, t in zip(top, targets)) / len(targets), 3)
        out[f"in_top{k}_by_verb"] = {v: round(sum(x) / len(x), 3) for v, x in sorted(in_by_verb.items())}
    return out


def rate(fn, items) -> float:
    start = time.perf_counter()
    fn(items)
    return len(items) / (time.perf_counter() - start)


def prompt_tokens(planner: LocalPlanner, ctxs: list[PlannerContext]) -> dict:
    lengths = sorted(
        len(planner.tokenizer(policy_prompt(c, planner.prompt_format)[0], add_special_tokens=False)["input_ids"])
        for c in ctxs
    )
    return {"mean": round(sum(lengths) / len(lengths), 1), "max": lengths[-1]}


def measure(model: str, args, ctxs, splits: dict[str, Path]) -> dict:
    fresh = lambda: LocalPlanner(model, num_beams=4)  # noqa: E731  (new planner: no cached beams)
    p1, p4, pb = fresh(), fresh(), fresh()
    out = {
        "prompt": p1.prompt_format.__dict__,
        "prompt_tokens": prompt_tokens(p1, ctxs),
        "greedy_single_per_s": round(rate(lambda cs: [p1.propose_batch([c]) for c in cs], ctxs), 1),
        "beam4_single_per_s": round(rate(lambda cs: [p4.propose(c, 4) for c in cs], ctxs), 1),
        "greedy_batched16_per_s": round(
            rate(lambda cs: [pb.propose_batch(cs[i : i + 16]) for i in range(0, len(cs), 16)], ctxs), 1
        ),
    }
    # the 8 beams a DDCG step asks for: the grammar's beam search (the planner's way) and transformers' generate
    searches = [(policy_prompt(c, p1.prompt_format)[0], frozenset(policy_prompt(c, p1.prompt_format)[1])) for c in ctxs]
    for name, reference in (("beam8_grammar_per_s", False), ("beam8_generate_per_s", True)):
        out[name] = round(rate(lambda xs: [p1._beam_search(q, 8, v, reference) for q, v in xs], searches), 1)
    out["beam8_ms_per_call"] = round(1000 / out["beam8_grammar_per_s"], 1)
    out["beam8_generate_ms_per_call"] = round(1000 / out["beam8_generate_per_s"], 1)
    out["grammar_speedup"] = round(out["beam8_grammar_per_s"] / out["beam8_generate_per_s"], 2)
    out["next_action"] = {
        s: next_action_accuracy(fresh(), path, args.accuracy_episodes, tuple(args.widths)) for s, path in splits.items()
    }
    if args.own_state_episodes:
        limit = load_params("params.yaml").evaluation.step_limit
        out["own_states"] = {
            s: own_state_metrics(fresh(), spread(load_split(path), args.own_state_episodes), limit)
            for s, path in splits.items()
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="models/planner")
    ap.add_argument("--baseline", help="a second planner checkpoint measured in the same run (before/after)")
    ap.add_argument("--episodes", default="data/episodes/validation.parquet")
    ap.add_argument("--test-episodes", default="data/test_episodes", help="folder of the test splits, if built")
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--accuracy-episodes", type=int, default=30)
    ap.add_argument("--own-state-episodes", type=int, default=0, help="LID rollouts per split for `own_states`")
    ap.add_argument(
        "--widths", type=int, nargs="+", default=[4, 8], help="candidate counts to check the expert against"
    )
    ap.add_argument("--out", default="reports/planner_speed.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ctxs = contexts(args.episodes, args.n)
    splits = {"validation": Path(args.episodes)}
    splits |= {s: p for s in TEST_SPLITS if (p := Path(args.test_episodes) / f"{s}.parquet").exists()}
    models = {"after": args.model, **({"before": args.baseline} if args.baseline else {})}
    out = {"torch_threads": args.threads, "contexts": len(ctxs), "models": {}}
    for name, model in models.items():
        out["models"][name] = {"path": model, **measure(model, args, ctxs, splits)}
    if args.baseline:
        a, b = out["models"]["after"], out["models"]["before"]
        out["after_over_before"] = {
            k: round(a[k] / b[k], 2) for k in ("greedy_single_per_s", "beam4_single_per_s", "greedy_batched16_per_s")
        }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
