"""DVC stage: choose tau, beta, C_F's threshold and DGAP's threshold on the validation split (params `evaluation`).
Outs: reports/tuning.json."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline.critics.base import critic_dirs  # noqa: E402
from pipeline.evaluation.flow import tune_flow  # noqa: E402

if __name__ == "__main__":
    run_stage(
        "tune",
        lambda p: tune_flow(
            p,
            "data/episodes",
            "models/planner",
            critic_dirs(tune=True),
            "data/critic_data",
            "data/records/tuning",
            "reports/tuning.json",
            "reports/plots/sr_vs_tau.csv",
        ),
    )
