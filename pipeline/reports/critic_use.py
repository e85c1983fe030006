"""How often each critic rejected what it judged online, from a method's records."""

from __future__ import annotations

REJECTED_BY_SCORE = ("low_quality", "low_score")  # C_Q's verdict, DGAP's


def rejection_shares(records: list[dict]) -> dict:
    """Of the proposals C_F (p_feasible set) and C_Q or DGAP's score (quality set) judged, the share each rejected;
    None where a critic judged nothing."""
    proposals = [p for r in records for s in r.get("step_records") or [] for p in s.get("proposals") or []]
    cf = [p for p in proposals if p.get("p_feasible") is not None]
    score = [p for p in proposals if p.get("quality") is not None]

    def pct(judged, rejected):
        return 100.0 * sum(p.get("verdict") in rejected for p in judged) / len(judged) if judged else None

    return {
        "cf_judged": len(cf),
        "cf_rejected_pct": pct(cf, ("infeasible",)),
        "score_judged": len(score),
        "score_rejected_pct": pct(score, REJECTED_BY_SCORE),
    }
