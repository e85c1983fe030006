"""DVC stages evaluate / ablations: `python stages/run_evaluation.py main|ablations` runs the methods on the test
splits (and the planner alone on validation too); a method the planner backend cannot play is skipped
(pipeline.agents.registry.needs_llm_backend). Not named evaluate.py: on sys.path it would shadow the `evaluate`
package. Outs: data/records/<main|ablations>/."""

import sys

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline.critics.base import CRITIC_DIRS, PROGRESS_CQ_DIR  # noqa: E402
from pipeline.evaluation.flow import ABLATIONS, TEST_SPLITS, evaluate_flow  # noqa: E402

ABLATION_CRITICS = {**CRITIC_DIRS, "quality_progress": PROGRESS_CQ_DIR}  # ddcg_cq_progress's C_Q


def body(p, which: str):
    methods = [m for m in p.evaluation.methods if (m in ABLATIONS) == (which == "ablations")]
    out = evaluate_flow(
        p,
        methods,
        list(TEST_SPLITS),
        "data/test_episodes",  # built by build_test_episodes from episodes.test_seed
        "models/planner",
        ABLATION_CRITICS if which == "ablations" else CRITIC_DIRS,
        "reports/tuning.json",
        f"data/records/{which}",
    )
    if which == "main" and "lid" in methods:  # the planner alone on validation too (issue: every split)
        evaluate_flow(
            p,
            ["lid"],
            ["validation"],
            "data/episodes",
            "models/planner",
            CRITIC_DIRS,
            "reports/tuning.json",
            f"data/records/{which}",
        )
    return {"jobs": len(out)}


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) == 2 else ""
    if which not in ("main", "ablations"):
        sys.exit("usage: run_evaluation.py main|ablations")
    run_stage("evaluate" if which == "main" else "ablations", lambda p: body(p, which))
