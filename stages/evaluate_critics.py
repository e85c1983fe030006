"""DVC stage: held-out critic quality (C_F accuracy/F1/AUROC; C_Q and DGAP MSE, Spearman, expert_top1) on
validation and the three test splits. Metrics: reports/critic_metrics.json."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.critics.base import critic_dirs  # noqa: E402
from pipeline.critics.flow import evaluate_critics_flow  # noqa: E402

if __name__ == "__main__":
    run_stage(
        "evaluate_critics",
        lambda p: evaluate_critics_flow(
            critic_dirs(), (paths.CRITIC_DATA, paths.CRITIC_TEST_DATA), paths.CRITIC_METRICS, p.critics.scoring
        ),
    )
