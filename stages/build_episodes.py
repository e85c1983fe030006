"""DVC stage: train and validation episodes with expert plans (params `episodes`, except the test side).

Outs: data/episodes/{train,validation}.parquet; metrics: reports/episodes_metrics.json."""

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.tasks.flow import build_episodes_flow  # noqa: E402


def main() -> None:
    run_stage("build_episodes", lambda p: build_episodes_flow(p.episodes, paths.EPISODES, paths.EPISODES_METRICS))


if __name__ == "__main__":
    main()
