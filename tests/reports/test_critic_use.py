"""The share of judged candidates each critic rejected online."""

from pipeline.reports.critic_use import rejection_shares


def _p(verdict, pf=None, q=None):
    return {"verdict": verdict, "p_feasible": pf, "quality": q}


def test_each_critic_is_counted_over_what_it_judged():
    steps = [
        {"proposals": [_p("infeasible", 0.1), _p("low_quality", 0.9, 3.0), _p("chosen", 0.8, 9.0)]},
        {"proposals": [_p("chosen", 0.9, 8.0), _p("unused")]},
    ]
    got = rejection_shares([{"step_records": steps}])
    assert got == {"cf_judged": 4, "cf_rejected_pct": 25.0, "score_judged": 3, "score_rejected_pct": 100.0 / 3}
    dgap = rejection_shares([{"step_records": [{"proposals": [_p("low_score", q=1.0), _p("chosen", q=9.0)]}]}])
    assert dgap["cf_rejected_pct"] is None and dgap["score_rejected_pct"] == 50.0
