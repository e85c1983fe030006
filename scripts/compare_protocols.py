"""Methods under two evaluation protocols on the same validation episodes: SR, steps, how episodes end, paired tests.

`run`: evaluate methods on the first `--episodes` of the validation split (evenly spaced, as `tune` takes them)
with the models under models/ and the tuning in reports/tuning.json, into a records folder. It imports the
`pipeline` of the current directory, so a checkout of older code (a git worktree) runs its own protocol:
    (cd ../old-checkout && PYTHONPATH=. python /path/to/scripts/compare_protocols.py run --out /tmp/old ...)
`compare`: pair two (or more) such folders by episode and write a JSON and a markdown table. The first folder
is the reference of the paired tests (b: episodes only it solved, c: only the other). Validation only: the test
splits are never read.

Usage:
  python scripts/compare_protocols.py run --out DIR [--methods lid ddcg] [--episodes 50] [--budget 8]
      [--tuning reports/experiments/episode_end/tuning.json] [--no-restore]
      [--program-writer models/program_writer] [--critic-dir quality=DIR]
      [--critics feasibility quality]  (those the methods use; none for lid, lid_checked, inner_monologue,
      mldt, ddcg_oracle)
  python scripts/compare_protocols.py compare --runs old=DIR new8=DIR2 --out reports/experiments/episode_end
  python scripts/compare_protocols.py versus --run DIR2 --ref ddcg --out reports/experiments/episode_end
  python scripts/compare_protocols.py rejections --root data/records/tuning --out reports/experiments/episode_end
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path.cwd()))  # the pipeline of the checkout it is run from (see the docstring)

import pipeline.orchestration  # noqa: E402,F401  (first: Prefect's settings before Prefect is imported)


def run(args) -> None:
    from pipeline.config import load_params
    from pipeline.critics.base import critic_dirs
    from pipeline.evaluation.flow import episode_rows, spec_from_tuning
    from pipeline.evaluation.runner import run_jobs

    params = load_params()
    changes = {"candidate_budget": args.budget}  # params keys of the new protocol only
    if args.no_restore:
        changes["tree_planner_restore"] = False
    changes = {k: v for k, v in changes.items() if v is not None}
    if changes:
        ev = params.evaluation.model_copy(update=changes)
        params = params.model_copy(update={"evaluation": ev})
    tuning = json.loads(Path(args.tuning).read_text())
    dirs = critic_dirs(tune=True) if args.critics is None else critic_dirs(args.critics)
    for item in args.critic_dir:  # another checkpoint for a critic, e.g. one trained by scripts/critic_sweep.py --keep
        name, sep, path = item.partition("=")
        if not sep or name not in dirs:
            raise SystemExit(f"--critic-dir {item!r}: expected NAME=DIR with NAME one of {sorted(dirs)}")
        dirs[name] = path
    spec = dataclasses.replace(
        spec_from_tuning(params, "models/planner", dirs, tuning), program_writer_dir=args.program_writer
    )
    rows = {"validation": episode_rows("data/episodes", "validation", args.episodes)}
    run_jobs(
        [(m, "validation") for m in args.methods],
        rows,
        spec,
        args.out,
        task_runner=params.evaluation.task_runner,
        workers=args.workers,
    )
    print(f"records under {args.out}")


def _method_rows(name: str, folder: Path) -> dict[str, list[dict]]:
    from pipeline.records import read_records

    out = {}
    for path in sorted(folder.glob("*/validation.jsonl")):
        recs = read_records(path)
        if recs:
            out[path.parent.name] = recs
    if not out:
        raise SystemExit(f"{name}: no validation records under {folder}")
    return out


def compare(args) -> None:
    from pipeline.reports.expert_agreement import expert_agreements
    from pipeline.reports.stats import by_episode, paired, wilson
    from pipeline.tasks.splits import load_splits

    runs = dict(item.split("=", 1) for item in args.runs)
    data = {name: _method_rows(name, Path(folder)) for name, folder in runs.items()}
    episodes = {e.episode_id: e for e in load_splits("data/episodes")["validation"]}
    ref_name = next(iter(runs))
    methods = [m for m in data[ref_name] if all(m in d for d in data.values())]
    table = []
    for m in methods:
        ref = by_episode(data[ref_name][m])
        agreement = expert_agreements({name: data[name][m] for name in runs}, episodes, workers=args.workers)
        for name in runs:
            recs = data[name][m]
            n, k = len(recs), sum(bool(r["success"]) for r in recs)
            lo, hi = wilson(k, n)
            ends = [r["stop_reason"] for r in recs]
            t = paired(ref, by_episode(recs)) if name != ref_name else None
            steps = sum(r["steps"] for r in recs)
            table.append(
                {
                    "method": m,
                    "protocol": name,
                    "episodes": n,
                    "successes": k,
                    "sr": round(100 * k / n, 1),
                    "sr_ci": [round(lo, 1), round(hi, 1)],
                    "mean_steps": round(steps / n, 1),
                    "step_limit_pct": round(100 * ends.count("step_limit") / n, 1),
                    "planner_stop_pct": round(100 * ends.count("planner_stop") / n, 1),
                    "candidates_per_step": round(sum(r.get("candidates_considered", 0) for r in recs) / steps, 2)
                    if steps and "candidates_considered" in recs[0]
                    else None,
                    "expert_in_considered_pct": _round(agreement[name].get("expert_in_considered_pct")),
                    # where the expert's action and another candidate got a C_Q (DGAP) score online
                    "ranked_states": agreement[name].get("ranked_states"),
                    "cq_expert_top1_pct": _round(agreement[name].get("cq_expert_top1_pct")),
                    "planner_expert_top1_pct": _round(agreement[name].get("planner_expert_top1_pct")),
                    **{
                        k: _round(agreement[name].get(k))
                        for k in (
                            "expert_sole_shortest_pct",
                            "cq_shortest_top1_pct",
                            "planner_shortest_top1_pct",
                            "room_walk_ranked",
                            "cq_shortest_top1_room_walk_pct",
                            "cq_shortest_top1_other_pct",
                        )
                    },
                    "vs_ref": None if t is None else {"b": t.ref_only, "c": t.other_only, "pairs": t.pairs, "p": t.p},
                }
            )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "comparison.json").write_text(
        json.dumps({"runs": list(runs), "reference": ref_name, "note": args.note, "rows": table}, indent=2) + "\n"
    )
    lines = [
        f"Validation, {table[0]['episodes'] if table else 0} tune episodes; b:c against `{ref_name}` "
        "(b: only it solved), exact McNemar p." + (f" {args.note}" if args.note else ""),
        "",
        "| method | protocol | SR (k/n) [95% CI] | mean steps | ends at step limit % | ends at planner stop % "
        "| candidates / step | expert among considered % | expert first by C_Q / by the planner, % of ranked states "
        "| top candidate as short as the expert's, C_Q / the planner, % (C_Q at room walks / elsewhere) | b:c, p |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table:
        vs = r["vs_ref"]
        lines.append(
            f"| {r['method']} | {r['protocol']} | {r['sr']} ({r['successes']}/{r['episodes']}) "
            f"[{r['sr_ci'][0]}, {r['sr_ci'][1]}] | {r['mean_steps']} | {r['step_limit_pct']} | "
            f"{r['planner_stop_pct']} | {r['candidates_per_step'] if r['candidates_per_step'] is not None else '-'} "
            f"| {r['expert_in_considered_pct'] if r['expert_in_considered_pct'] is not None else '-'} | "
            + _ranked(r)
            + _shortest(r)
            + ("-" if vs is None else f"{vs['b']}:{vs['c']}, p {_p(vs['p'])}")
            + " |"
        )
    (out / "comparison.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _ranked(r: dict) -> str:
    if not r.get("ranked_states"):
        return "- | "
    return f"{r['cq_expert_top1_pct']} / {r['planner_expert_top1_pct']} of {r['ranked_states']} | "


def _shortest(r: dict) -> str:
    if not r.get("ranked_states"):
        return "- | "
    return (
        f"{r['cq_shortest_top1_pct']} / {r['planner_shortest_top1_pct']} "
        f"({r['cq_shortest_top1_room_walk_pct']} of {r['room_walk_ranked']} / {r['cq_shortest_top1_other_pct']}) | "
    )


def versus(args) -> None:
    """Within one run: each method paired with `--ref` on the same episodes, Holm over the family."""
    from pipeline.reports.stats import adjust, by_episode, paired, wilson

    data = _method_rows("run", Path(args.run))
    if args.ref not in data:
        raise SystemExit(f"no {args.ref} records under {args.run}")
    ref = by_episode(data[args.ref])
    tests = {m: paired(ref, by_episode(recs)) for m, recs in data.items() if m != args.ref}
    adjust(list(tests.values()))
    lines = [
        f"Validation, {len(data[args.ref])} tune episodes, one run; b: only {args.ref} solved, c: only the row; "
        "exact McNemar p, Holm over the rows." + (f" {args.note}" if args.note else ""),
        "",
        f"| method | SR (k/n) [95% CI] | b:c vs {args.ref} | p | Holm p |",
        "|---|---|---|---|---|",
    ]
    rows = []
    for m, recs in sorted(data.items(), key=lambda kv: -sum(bool(r["success"]) for r in kv[1])):
        k, n = sum(bool(r["success"]) for r in recs), len(recs)
        lo, hi = wilson(k, n)
        t = tests.get(m)
        cells = ["-", "-", "-"] if t is None else [f"{t.ref_only}:{t.other_only}", _p(t.p), _p(t.p_holm)]
        lines.append(f"| {m} | {100 * k / n:.1f} ({k}/{n}) [{lo:.1f}, {hi:.1f}] | " + " | ".join(cells) + " |")
        rows.append({"method": m, "successes": k, "episodes": n, **({} if t is None else t.as_dict())})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "versus.json").write_text(json.dumps({"ref": args.ref, "note": args.note, "rows": rows}, indent=2) + "\n")
    (out / "versus.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def rejections(args) -> None:
    """Per setting folder under `--root` (tune's records: one folder per setting), each method's SR and the share of
    judged candidates each critic rejected (pipeline.reports.critic_use)."""
    from pipeline.reports.critic_use import rejection_shares

    rows = []
    for folder in sorted(p for p in Path(args.root).iterdir() if p.is_dir()):
        for method, recs in _method_rows(folder.name, folder).items():
            k = sum(bool(r["success"]) for r in recs)
            shares = {key: (round(v, 1) if isinstance(v, float) else v) for key, v in rejection_shares(recs).items()}
            rows.append({"setting": folder.name, "method": method, "successes": k, "episodes": len(recs), **shares})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "rejections.json").write_text(json.dumps({"note": args.note, "rows": rows}, indent=2) + "\n")
    lines = [
        "Share of the candidates each critic judged that it rejected, per tune setting (validation)."
        + (f" {args.note}" if args.note else ""),
        "",
        "| setting | method | SR (k/n) | C_F rejected % of judged | C_Q / DGAP score rejected % of judged |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['setting']} | {r['method']} | {r['successes']}/{r['episodes']} | {r['cf_rejected_pct']} "
            f"({r['cf_judged']}) | {r['score_rejected_pct']} ({r['score_judged']}) |"
        )
    (out / "rejections.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _p(p: float) -> str:
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def _round(x):
    return None if x is None else round(x, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", required=True)
    r.add_argument("--methods", nargs="+", default=["lid", "lid_checked", "inner_monologue", "ddcg", "ddcg_no_cq"])
    r.add_argument("--episodes", type=int, default=50)
    r.add_argument("--budget", type=int, default=None, help="evaluation.candidate_budget (new protocol)")
    r.add_argument("--tuning", default="reports/tuning.json", help="tau, beta and thresholds from this file")
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--critics", nargs="*", default=None, help="those to load (default: tune's)")
    r.add_argument("--program-writer", default="models/program_writer", help="ProgPrompt's and Tree-Planner's")
    r.add_argument("--no-restore", action="store_true", help="Tree-Planner's backtracking without restoring")
    r.add_argument("--critic-dir", nargs="*", default=[], help="NAME=DIR: that critic's checkpoint from DIR")
    c = sub.add_parser("compare")
    c.add_argument("--runs", nargs="+", required=True, help="name=records_dir, the reference first")
    c.add_argument("--out", required=True)
    c.add_argument("--workers", type=int, default=2)
    c.add_argument("--note", default="", help="what the runs are, for the table's first line")
    v = sub.add_parser("versus")
    v.add_argument("--run", required=True, help="one records dir")
    v.add_argument("--ref", default="ddcg")
    v.add_argument("--out", required=True)
    v.add_argument("--note", default="")
    j = sub.add_parser("rejections")
    j.add_argument("--root", required=True, help="a folder of records folders (tune's data/records/tuning)")
    j.add_argument("--out", required=True)
    j.add_argument("--note", default="")
    args = ap.parse_args()
    {"run": run, "compare": compare, "versus": versus, "rejections": rejections}[args.cmd](args)


if __name__ == "__main__":
    main()
