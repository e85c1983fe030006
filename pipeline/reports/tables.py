"""Aggregate per-episode records into the paper's tables, with the paper's numbers beside ours."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pandas as pd

from pipeline.methods import TABLE2_METHODS, TABLE3_METHODS
from pipeline.records import summarize
from pipeline.reports.paper import NAMES, PAPER_DISCREPANCY, PAPER_NAMES, SPLIT_NAMES, SPLITS, TABLE2, TABLE3
from pipeline.reports.stats import ALPHA, Paired, adjust, by_episode, paired, wilson

REF = "ddcg"  # every other row of a table is tested against it
POOLED = "pooled"

NOTE = (
    "Measured on this project's re-creation of LID's VirtualHome benchmark (VirtualHome's symbolic "
    "evolving-graph simulator, generated episodes), not on LID's episode files."
)


def summary_frame(records_by_job: dict[tuple[str, str], list[dict]]) -> pd.DataFrame:
    rows = []
    for (method, split), recs in sorted(records_by_job.items()):
        s = summarize(recs)
        s.pop("failures_by_error_type", None)
        rows.append({"method": method, "split": split, **s, **sr_counts(recs)})
    return pd.DataFrame(rows)


def sr_counts(records: list[dict]) -> dict:
    """successes k of n episodes and SR's Wilson 95% interval (percent); empty when there are no records."""
    n = len(records)
    if n == 0:
        return {}
    k = sum(bool(r["success"]) for r in records)
    lo, hi = wilson(k, n)
    return {"successes": k, "sr_ci_low": lo, "sr_ci_high": hi}


def pooled_records(records_by_job: dict[tuple[str, str], list[dict]], method: str) -> list[dict]:
    """The method's records on the three test splits together."""
    return [r for s in SPLITS for r in records_by_job.get((method, s), [])]


def compare(records_by_job: dict[tuple[str, str], list[dict]], methods: list[str]) -> dict[tuple[str, str], Paired]:
    """DDCG against every other row of one table, per test split and pooled over them, paired by episode id.

    The Holm family is every comparison returned here: each (row, split) and (row, pooled) where the two
    methods share at least one episode."""
    ref = {s: by_episode(records_by_job.get((REF, s), []), s) for s in SPLITS}
    tests = {}
    for m in methods:
        if m == REF:
            continue
        other = {s: by_episode(records_by_job.get((m, s), []), s) for s in SPLITS}
        for s in SPLITS:
            tests[(m, s)] = paired(ref[s], other[s])
        tests[(m, POOLED)] = paired(
            {k: v for d in ref.values() for k, v in d.items()}, {k: v for d in other.values() for k, v in d.items()}
        )
    tests = {key: t for key, t in tests.items() if t.pairs}
    adjust(list(tests.values()))
    return tests


def _fmt(x) -> str:
    return "-" if x is None or (isinstance(x, float) and pd.isna(x)) else f"{x:.1f}"


def sr_cell(records: list[dict]) -> str:
    """`20.0 (20/100) [13.3, 28.9]`: SR, successes/episodes, Wilson 95% interval."""
    c = sr_counts(records)
    if not c:
        return "-"
    n = len(records)
    return f"{100.0 * c['successes'] / n:.1f} ({c['successes']}/{n}) [{c['sr_ci_low']:.1f}, {c['sr_ci_high']:.1f}]"


def short_reason(reason: str | None) -> str:
    """What a cell of a method without records says: the reason's head, before any ':' ("needs an LLM backend")."""
    return (reason or "not run").split(":")[0].strip()


def _p(p: float) -> str:
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def test_cell(t: Paired | None) -> str:
    if t is None:
        return "-"
    return f"{t.ref_only}:{t.other_only} of {t.pairs}, p {_p(t.p)}, Holm {_p(t.p_holm)}"


def _where(split: str) -> str:
    return "pooled over the three test splits" if split == POOLED else f"on {SPLIT_NAMES[split]}"


def significance_sentence(tests: dict[tuple[str, str], Paired]) -> str:
    """The differences significant at ALPHA after Holm, and only those."""
    if not tests:
        return "No paired comparison: DDCG or the other rows have no records on shared episodes."
    hits = [
        f"DDCG {'above' if t.ref_only > t.other_only else 'below'} {NAMES.get(m, m)} {_where(s)} "
        f"({t.ref_only}:{t.other_only} discordant episodes, Holm p {_p(t.p_holm)})"
        for (m, s), t in tests.items()
        if t.p_holm < ALPHA
    ]
    family = f"after Holm's correction over this table's {len(tests)} comparisons"
    if not hits:
        return f"No difference is significant at {ALPHA:g} {family}: all differences are ties at this sample size."
    return (
        f"Significant at {ALPHA:g} {family}: "
        + "; ".join(hits)
        + ". Every other difference is a tie at this sample size."
    )


COSTS = (  # summarize() key, column head
    ("candidates_per_step", "candidates considered / step"),
    ("planner_calls_per_step", "planner calls / step"),
    ("critic_texts_per_step", "critic texts / step"),
    ("fallbacks", "fallbacks / episode"),
    ("mean_steps", "steps / episode"),
)


def cost_table(records_by_job: dict[tuple[str, str], list[dict]], methods: list[str]) -> list[str]:
    """Markdown lines: each run method's mean costs, pooled over the three test splits."""
    lines = [
        "Cost, pooled over the three test splits (the candidate budget bounds the first column for the guided "
        "methods; open-loop methods count their program's or sampled plans' proposals):",
        "",
        "| Method | " + " | ".join(head for _, head in COSTS) + " |",
        "|" + "---|" * (1 + len(COSTS)),
    ]
    for m in methods:
        recs = pooled_records(records_by_job, m)
        if recs:
            s = summarize(recs)
            lines.append(f"| {NAMES.get(m, m)} | " + " | ".join(_fmt(s.get(k)) for k, _ in COSTS) + " |")
    return lines


def _table(
    records_by_job: dict[tuple[str, str], list[dict]],
    summary: pd.DataFrame,
    tests: dict[tuple[str, str], Paired],
    methods: list[str],
    paper: dict,
    provenance: str,
    title: str,
    reasons: dict[str, str],
) -> tuple[str, pd.DataFrame]:
    rows, md = [], []
    head = (
        "| Method | "
        + " | ".join(f"{SPLIT_NAMES[s]} Exec | {SPLIT_NAMES[s]} SR | paper Exec | paper SR" for s in SPLITS)
        + " | pooled SR |"
    )
    md += [
        f"# {title}",
        "",
        NOTE,
        "",
        provenance,
        "",
        "Exec is step-level (the paper's definition: executed / sent to the simulator); "
        "episode-level Exec (episodes with no failed action, the authors' code) is in the CSV. "
        "Each SR cell is SR (successes/episodes) [Wilson 95% interval]; pooled SR is over the three test splits.",
        "",
        PAPER_DISCREPANCY,
        "",
        head,
        "|" + "---|" * (2 + 4 * len(SPLITS)),
    ]
    for m in methods:
        ran = any(records_by_job.get((m, s)) for s in SPLITS)
        reason = short_reason(reasons.get(m))
        cells, row = [], {"method": m, "status": "run" if ran else reasons.get(m, reason)}
        for s in SPLITS:
            recs = records_by_job.get((m, s), [])
            hit = summary[(summary.method == m) & (summary.split == s)] if len(summary) else summary
            ours = hit.iloc[0] if len(hit) and recs else None
            p_exec, p_sr = paper.get(m, {}).get(s, (None, None))
            if ran:
                cells += [_fmt(ours["exec_step"] if ours is not None else None), sr_cell(recs)]
            else:
                cells += [reason, reason]
            cells += [_fmt(p_exec), _fmt(p_sr)]
            t = tests.get((m, s))
            row.update(
                {
                    f"{s}_exec_step": ours["exec_step"] if ours is not None else None,
                    f"{s}_sr": ours["sr"] if ours is not None else None,
                    f"{s}_successes": ours["successes"] if ours is not None else None,
                    f"{s}_sr_ci_low": ours["sr_ci_low"] if ours is not None else None,
                    f"{s}_sr_ci_high": ours["sr_ci_high"] if ours is not None else None,
                    f"{s}_exec_episode": ours["exec_episode"] if ours is not None else None,
                    f"{s}_goal_progress": ours.get("goal_progress") if ours is not None else None,
                    f"{s}_episodes": len(recs),
                    f"{s}_paper_exec": p_exec,
                    f"{s}_paper_sr": p_sr,
                    f"{s}_p_vs_ddcg": t.p if t else None,
                    f"{s}_p_holm_vs_ddcg": t.p_holm if t else None,
                }
            )
        pooled = pooled_records(records_by_job, m)
        cells.append(sr_cell(pooled) if ran else reason)
        t = tests.get((m, POOLED))
        row.update(
            {
                "pooled_episodes": len(pooled),
                **{f"pooled_{k}": v for k, v in sr_counts(pooled).items()},
                "pooled_p_vs_ddcg": t.p if t else None,
                "pooled_p_holm_vs_ddcg": t.p_holm if t else None,
            }
        )
        name = NAMES.get(m, m) + (f" (paper: {PAPER_NAMES[m]})" if m in PAPER_NAMES else "")
        md.append(f"| {name} | " + " | ".join(cells) + " |")
        rows.append(row)
    others = [m for m in methods if m != REF]
    md += [
        "",
        "Paired against DDCG on the same episodes (exact McNemar test on the discordant episodes). Each cell is "
        "b:c of n, p, Holm: b episodes only DDCG solved, c only the row solved, n episodes both ran; p two-sided; "
        "Holm over every comparison in this table (each row x split, and pooled).",
        "",
        "| vs DDCG | " + " | ".join(SPLIT_NAMES[s] for s in SPLITS) + " | pooled |",
        "|" + "---|" * (2 + len(SPLITS)),
    ]
    for m in others:
        ran = any(records_by_job.get((m, s)) for s in SPLITS)
        cells = [test_cell(tests.get((m, s))) if ran else short_reason(reasons.get(m)) for s in (*SPLITS, POOLED)]
        md.append(f"| {NAMES.get(m, m)} | " + " | ".join(cells) + " |")
    md += ["", significance_sentence(tests), "", *cost_table(records_by_job, methods)]
    # the full reason once, where the cells could only carry its head
    md += [
        f"{NAMES.get(m, m)}: {reasons[m]}."
        for m in methods
        if m in reasons
        and reasons[m] != short_reason(reasons[m])
        and not any(records_by_job.get((m, s)) for s in SPLITS)
    ]
    return "\n".join(md) + "\n", pd.DataFrame(rows)


def write_tables(
    records_by_job: dict[tuple[str, str], list[dict]],
    provenance: str,
    out_dir: str | Path,
    reasons: dict[str, str] | None = None,
) -> dict[str, dict[tuple[str, str], Paired]]:
    """Tables 2 and 3 (md, csv) and eval_summary.csv; returns each table's paired tests against DDCG.

    reasons: method -> why it has no records ("needs an LLM backend: ..."); its head before ':' is printed in place
    of numbers and the whole reason below the table."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summary_frame(records_by_job)
    tests = {}
    for name, methods, paper, title in [
        ("table2", list(TABLE2_METHODS), TABLE2, "Table 2: main results"),
        ("table3", list(TABLE3_METHODS), TABLE3, "Table 3: ablations"),
    ]:
        tests[name] = compare(records_by_job, methods)
        md, df = _table(records_by_job, summary, tests[name], methods, paper, provenance, title, reasons or {})
        (out / f"{name}.md").write_text(md)
        df.to_csv(out / f"{name}.csv", index=False)
    summary.to_csv(out / "eval_summary.csv", index=False)
    return tests


def failures_table(records_by_job: dict[tuple[str, str], list[dict]]) -> pd.DataFrame:
    """Failed simulator steps by error type, per method (all test splits together)."""
    counts: dict[str, Counter] = {}
    for (method, split), recs in records_by_job.items():
        c = counts.setdefault(method, Counter())
        for r in recs:
            c.update(r.get("failures_by_error_type", {}))
    df = pd.DataFrame({m: dict(c) for m, c in counts.items()}).fillna(0).astype(int).T
    return df.sort_index()
