"""DVC stages train_critic@<short> (dvc.yaml's foreach, one per entry of pipeline.critics.base.CRITICS):
`python stages/train_critic.py <critic>`, e.g. `quality`, C_Q trained with `critics.quality`.
Outs: the critic's model_dir, train_report and curves_dir."""

import sys

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.critics.base import CRITICS  # noqa: E402
from pipeline.critics.flow import train_critic_flow  # noqa: E402


def body(p, name: str) -> dict:
    spec = CRITICS[name]
    return train_critic_flow(
        spec.kind,
        p.critics.train_params(spec.params),
        paths.CRITIC_DATA,
        spec.model_dir,
        spec.train_report,
        spec.curves_dir,
    )


if __name__ == "__main__":
    name = sys.argv[1] if len(sys.argv) == 2 else ""
    if name not in CRITICS:
        sys.exit(f"usage: train_critic.py {{{'|'.join(CRITICS)}}}")
    run_stage(CRITICS[name].stage, lambda p: body(p, name))
