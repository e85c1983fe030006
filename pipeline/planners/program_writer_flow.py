"""Prefect flow of the `train_program_writer` stage."""

from __future__ import annotations

from pathlib import Path

from prefect import flow
from tqdm import tqdm

from pipeline.agents.program_executor import program_metrics
from pipeline.config import ProgramWriterParams
from pipeline.io import atomic_path, write_json
from pipeline.planners.program_writer import ProgramWriter, program_example, train_program_writer
from pipeline.tasks.splits import load_split


@flow(name="train-program-writer", log_prints=False, persist_result=False)
def train_program_writer_flow(
    params: ProgramWriterParams, episodes_dir: str, planner_dir: str, out_dir: str, report_path: str
) -> dict:
    """Train the program writer (on from the step policy in `planner_dir` with `params.warm_start`), then measure
    its greedy programs on validation."""
    train_eps = load_split(Path(episodes_dir) / "train.parquet")
    val_eps = load_split(Path(episodes_dir) / "validation.parquet")
    train = [program_example(ep) for ep in tqdm(train_eps, desc="programs", unit="episode")]
    val = [program_example(ep) for ep in val_eps]
    with atomic_path(out_dir) as tmp:
        meta = train_program_writer(train, val, params, tmp, init_from=planner_dir if params.warm_start else None)
        writer = ProgramWriter(tmp)
        meta["validation"] = program_metrics(writer, val_eps, val)
    write_json(meta, report_path)
    return meta
