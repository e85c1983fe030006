"""DVC stage: held-out critic quality (C_F accuracy/F1/AUROC; C_Q and DGAP MSE, Spearman, expert_top1) on
validation and the three test splits; the C_Q on progress labels against its own labels (`cq_progress`).
Metrics: reports/critic_metrics.json."""

import json
from pathlib import Path

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline.critics.evaluation import evaluate_regressor  # noqa: E402
from pipeline.critics.flow import evaluate_critics_flow  # noqa: E402
from pipeline.critics.model import load_critic_data  # noqa: E402
from pipeline.critics.scorer import load_critic  # noqa: E402
from pipeline.io import write_json  # noqa: E402

MODELS = {"feasibility": "models/cf", "quality": "models/cq", "dgap": "models/dgap"}
DATA = ("data/critic_data", "data/critic_test_data")
REPORT = "reports/critic_metrics.json"


def with_progress_critic(report: dict) -> dict:
    """The progress C_Q on each split's feasible rows, scored against `progress_score`, the label it learned."""
    critic = load_critic("models/cq_progress")
    report["critics"]["cq_progress"] = {"path": "models/cq_progress", "train_rows": critic.meta.get("train_rows")}
    for split, entry in report["splits"].items():
        path = next(Path(d) / f"{split}.parquet" for d in DATA if (Path(d) / f"{split}.parquet").exists())
        df = load_critic_data(path)
        df = df[df["feasible"] == 1].assign(score=df["progress_score"])
        entry["cq_progress"] = evaluate_regressor(critic, df)
    return report


def body(p):
    evaluate_critics_flow(MODELS, DATA, REPORT)
    write_json(with_progress_critic(json.loads(Path(REPORT).read_text())), REPORT)


if __name__ == "__main__":
    run_stage("evaluate_critics", body)
