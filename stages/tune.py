"""DVC stage: choose tau, beta, C_F's threshold and DGAP's threshold on the validation split (params `evaluation`).
Outs: reports/tuning.json."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.critics.base import critic_dirs  # noqa: E402
from pipeline.evaluation.flow import tune_flow  # noqa: E402

if __name__ == "__main__":
    run_stage(
        "tune",
        lambda p: tune_flow(
            p,
            paths.EPISODES,
            paths.PLANNER,
            critic_dirs(tune=True),
            paths.CRITIC_DATA,
            paths.TUNING_RECORDS,
            paths.TUNING,
            paths.SR_VS_TAU,
        ),
    )
