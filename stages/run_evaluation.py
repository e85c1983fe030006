"""DVC stage evaluate: every method of Tables 2 and 3 on the test splits, and the planner alone on validation too;
ProgPrompt and Tree-Planner read the program writer under the local backend. The main
methods and the ablations run on one pool, a chunk of episodes running every method in one process, so that the
planner's and critics' caches serve each state once for all of them. Not named evaluate.py: on sys.path it would
shadow the `evaluate` package. Outs: data/records/main/ and data/records/ablations/."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline.critics.base import critic_dirs  # noqa: E402
from pipeline.evaluation.flow import evaluate_flow  # noqa: E402
from pipeline.methods import ABLATIONS  # noqa: E402
from pipeline.tasks.generator import TEST_SPLITS  # noqa: E402

RECORDS = {"main": "data/records/main", "ablations": "data/records/ablations"}


def body(p):
    methods = list(p.evaluation.methods)
    records = {m: RECORDS["ablations" if m in ABLATIONS else "main"] for m in methods}
    out = evaluate_flow(
        p,
        methods,
        list(TEST_SPLITS),
        "data/test_episodes",  # built by build_test_episodes from episodes.test_seed
        "models/planner",
        critic_dirs(),  # ddcg_cq_progress's C_Q too
        "reports/tuning.json",
        records,
        program_writer_dir="models/program_writer",
    )
    if "lid" in methods:  # the planner alone on validation too (issue: every split)
        evaluate_flow(
            p,
            ["lid"],
            ["validation"],
            "data/episodes",
            "models/planner",
            critic_dirs(tune=True),  # lid reads none; the same as before the stages merged
            "reports/tuning.json",
            RECORDS["main"],
        )
    return {"jobs": len(out)}


if __name__ == "__main__":
    run_stage("evaluate", body)
