"""DVC stage evaluate: every method of Tables 2 and 3 on the test splits, and the planner alone on validation too;
ProgPrompt and Tree-Planner read the program writer under the local backend. The main
methods and the ablations run on one pool, a chunk of episodes running every method in one process, so that the
planner's and critics' caches serve each state once for all of them. Not named evaluate.py: on sys.path it would
shadow the `evaluate` package. Outs: data/records/main/ and data/records/ablations/."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.critics.base import critic_dirs  # noqa: E402
from pipeline.evaluation.flow import MoreJobs, evaluate_flow  # noqa: E402
from pipeline.methods import ABLATIONS  # noqa: E402
from pipeline.tasks.generator import TEST_SPLITS  # noqa: E402


def body(p):
    methods = list(p.evaluation.methods)
    records = {m: paths.ABLATION_RECORDS if m in ABLATIONS else paths.MAIN_RECORDS for m in methods}
    # the planner alone on validation too (issue: every split), queued on the same pool after the test splits
    more = [MoreJobs(["lid"], ["validation"], paths.EPISODES, critic_dirs(tune=True), paths.MAIN_RECORDS)]
    out = evaluate_flow(
        p,
        methods,
        list(TEST_SPLITS),
        paths.TEST_EPISODES,  # built by build_test_episodes from episodes.test_seed
        paths.PLANNER,
        critic_dirs(),
        paths.TUNING,
        records,
        program_writer_dir=paths.PROGRAM_WRITER,
        more=more if "lid" in methods else None,
    )
    return {"jobs": len(out)}


if __name__ == "__main__":
    run_stage("evaluate", body)
