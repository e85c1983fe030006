"""Prefect flows of the `synthesize`, `train_critic@<critic>` and `evaluate_critics` stages."""

from __future__ import annotations

from pathlib import Path

from prefect import flow

from pipeline.config import CriticScoringParams, CriticTrainParams, SynthesisParams
from pipeline.io import atomic_path, write_json, write_parquet
from pipeline.tasks.generator import SPLITS

FP32_SPLIT = "validation"  # where int8 is checked against fp32


@flow(name="synthesize-critic-data", log_prints=False, persist_result=False)
def synthesize_flow(
    params: SynthesisParams,
    splits: tuple[str, ...],
    episodes_dir: str,
    planner_dir: str,
    out_dir: str,
    report_path: str,
) -> dict:
    """Critic data of `splits` (each from its own seeded stream, so either side can be rebuilt alone)."""
    import pandas as pd

    from pipeline.critics.synthesis import SentenceSimilarity, synthesize
    from pipeline.planners.local import LocalPlanner
    from pipeline.tasks.splits import load_split

    planner = LocalPlanner(planner_dir, num_beams=max(1, params.beam_candidates)) if params.beam_candidates else None
    similarity = SentenceSimilarity()
    stats, frames = {}, {}
    for split in splits:
        episodes = load_split(Path(episodes_dir) / f"{split}.parquet")
        cap = params.max_train_states if split == "train" else params.max_eval_states
        df, st = synthesize(
            episodes,
            split,
            planner,
            seed=params.seed,
            max_states=cap,
            negatives_per_state=params.negatives_per_state,
            suboptimal_per_state=params.suboptimal_per_state,
            beam_candidates=params.beam_candidates,
            similarity=similarity,
        )
        frames[split], stats[split] = df, st.to_dict()
        if split == "train" and params.visited_episodes:
            from pipeline.agents.visits import visited_states
            from pipeline.critics.visited import visited_rows

            visited = visited_rows(
                episodes[: params.visited_episodes],
                planner,
                max_steps=params.visited_max_steps,
                candidates=max(1, params.beam_candidates),
                seed=params.seed,
                similarity=similarity,
                visit=visited_states,
            )
            frames[split] = pd.concat([df, visited], ignore_index=True)
            stats[split]["visited_rows_by_kind"] = {str(k): int(v) for k, v in visited["kind"].value_counts().items()}
    with atomic_path(out_dir) as tmp:  # all splits appear together or not at all
        tmp.mkdir()
        for split, df in frames.items():
            write_parquet(df, tmp / f"{split}.parquet")
    write_json(stats, report_path)
    return stats


@flow(name="train-critic", log_prints=False, persist_result=False)
def train_critic_flow(
    kind: str,
    params: CriticTrainParams,
    data_dir: str,
    out_dir: str,
    report_path: str,
    curves_dir: str,
) -> dict:
    """One critic of kind `kind` into `out_dir`, its training curves (dvclive's file layout) into `curves_dir`
    (the stage's plots), both written atomically."""
    from pipeline.critics.training import load_critic_data, train_critic

    train = load_critic_data(Path(data_dir) / "train.parquet")
    val = load_critic_data(Path(data_dir) / "validation.parquet")
    with atomic_path(out_dir) as tmp, atomic_path(curves_dir) as curves_tmp:
        meta = train_critic(kind, train, val, params, tmp, curves_dir=curves_tmp)
    write_json(meta, report_path)
    return meta


@flow(name="evaluate-critics", log_prints=False, persist_result=False)
def evaluate_critics_flow(
    model_dirs: dict[str, str], data_dirs: tuple[str, ...], report_path: str, scoring: CriticScoringParams
) -> dict:
    """Every critic of `model_dirs` ({name: directory}) on every held-out split found in `data_dirs` (validation
    beside train, the test splits apart), scored by the scorer the agents use online (`scoring`: int8 when
    `quantize` is on); with int8, the fp32 metrics of the validation split beside them under "fp32" (int8 was
    chosen there; the test splits are scored as online only)."""
    from pipeline.critics import scorer
    from pipeline.critics.evaluation import evaluate_critics
    from pipeline.critics.training import load_critic_data

    files = {s: Path(d) / f"{s}.parquet" for d in data_dirs for s in SPLITS if (Path(d) / f"{s}.parquet").exists()}
    data = {s: load_critic_data(files[s]) for s in SPLITS if s != "train" and s in files}

    def evaluate(load, splits):
        return evaluate_critics(model_dirs, {s: data[s] for s in splits}, load=load)

    # as runner.components loads them
    metrics = evaluate(lambda p: scorer.load_critic_from_params(p, scoring), list(data))
    metrics["scorer"] = {"as_online": True, **scoring.model_dump()}
    if scoring.quantize and FP32_SPLIT in data:
        fp32_scoring = scoring.model_copy(update={"quantize": False})  # the rest as params say, no library default
        fp32 = evaluate(lambda p: scorer.load_critic_from_params(p, fp32_scoring), [FP32_SPLIT])
        metrics["fp32"] = {"splits": fp32["splits"], "targets": fp32["targets"]}
    write_json(metrics, report_path)
    return metrics
