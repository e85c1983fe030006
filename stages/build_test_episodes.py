"""DVC stage: the three test splits from `episodes.test_seed`, disjoint from train and validation.

Outs: data/test_episodes/{in_distribution,novel_scenes,novel_tasks}.parquet;
metrics: reports/test_episodes_metrics.json."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.tasks.flow import build_test_episodes_flow  # noqa: E402


def main() -> None:
    run_stage(
        "build_test_episodes",
        lambda p: build_test_episodes_flow(
            p.episodes, paths.EPISODES, paths.TEST_EPISODES, paths.TEST_EPISODES_METRICS
        ),
    )


if __name__ == "__main__":
    main()
