"""DVC stage: train the program writer (params `planner.program_writer`). Outs: models/program_writer/."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.planners.program_writer_flow import train_program_writer_flow  # noqa: E402

if __name__ == "__main__":
    run_stage(
        "train_program_writer",
        lambda p: train_program_writer_flow(
            p.planner.program_writer,
            paths.EPISODES,
            paths.PLANNER,
            paths.PROGRAM_WRITER,
            paths.PROGRAM_WRITER_TRAIN,
        ),
    )
