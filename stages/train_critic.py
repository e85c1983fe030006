"""DVC stages train_cf / train_cq / train_cq_progress / train_dgap:
`python stages/train_critic.py feasibility|quality|quality_progress|dgap` (params `critics.<kind>`; the progress
C_Q trains with `critics.quality`, on the `progress_score` label column). Outs: models/<cf|cq|cq_progress|dgap>/."""

import sys
import tempfile

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline.critics.flow import train_critic_flow  # noqa: E402
from pipeline.critics.synthesis import copy_with_label  # noqa: E402

DATA = "data/critic_data"
# argument -> (critic kind, model dir under models/, the critic-data column its labels come from)
CRITICS = {
    "feasibility": ("feasibility", "cf", "score"),
    "quality": ("quality", "cq", "score"),
    "quality_progress": ("quality", "cq_progress", "progress_score"),
    "dgap": ("dgap", "dgap", "score"),
}


def body(p, which: str) -> dict:
    kind, name, column = CRITICS[which]
    with tempfile.TemporaryDirectory(prefix=f"critic-data-{name}-") as tmp:
        data = DATA if column == "score" else str(copy_with_label(DATA, column, tmp))
        return train_critic_flow(
            kind, p.critics.train_params(kind), data, f"models/{name}", f"reports/critic_{name}_train.json"
        )


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) == 2 else ""
    if which not in CRITICS:
        sys.exit(f"usage: train_critic.py {{{'|'.join(CRITICS)}}}")
    run_stage(f"train_{CRITICS[which][1]}", lambda p: body(p, which))
