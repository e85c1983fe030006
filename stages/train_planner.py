"""DVC stage: train the `local` planner (params `planner.local`). Outs: models/planner/."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.planners.flow import train_planner_flow  # noqa: E402

if __name__ == "__main__":
    run_stage(
        "train_planner",
        lambda p: train_planner_flow(
            p.planner.local,
            p.evaluation,
            p.planner.num_candidates,
            paths.EPISODES,
            paths.PLANNER,
            paths.PLANNER_TRAIN,
        ),
    )
