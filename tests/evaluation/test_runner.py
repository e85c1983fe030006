"""The evaluation runner: records per episode, resume after a kill, same records on rerun."""
import json

import numpy as np
import pytest

from pipeline.agents.base import TIME_FIELDS
from pipeline.evaluation import runner
from pipeline.evaluation.runner import EvalSpec, episode_seed, read_records, run_jobs
from pipeline.reports.tables import summarize
from tests.agents.agent_fakes import ScriptedPlanner, make_episode


class ConstantCritic:
    def p_feasible(self, texts):
        return np.full(len(texts), 0.9)

    def score(self, texts):
        return np.full(len(texts), 9.0)


@pytest.fixture
def fake_components(monkeypatch):
    monkeypatch.setattr(runner, "components", lambda spec: (ScriptedPlanner(), {"feasibility": ConstantCritic(), "quality": ConstantCritic(), "dgap": ConstantCritic()}))


@pytest.fixture
def episodes(apartment1):
    return {"test": [make_episode(apartment1, episode_id=f"ep-{i}").to_row() for i in range(3)]}


def strip_times(rec: dict) -> dict:
    rec = {k: v for k, v in rec.items() if k not in TIME_FIELDS}
    rec["step_records"] = [{k: v for k, v in s.items() if k not in TIME_FIELDS} for s in rec.get("step_records", [])]
    return rec


SPEC = EvalSpec({}, "unused", 2, {}, {"max_steps": 20})


def test_records_resume_and_determinism(tmp_path, episodes, fake_components):
    jobs = [("lid", "test"), ("ddcg", "test")]
    paths = run_jobs(jobs, episodes, SPEC, tmp_path / "a", task_runner="sequential")
    full = {j: [strip_times(r) for r in read_records(p)] for j, p in paths.items()}
    assert [r["episode_id"] for r in full[("lid", "test")]] == ["ep-0", "ep-1", "ep-2"]
    assert all(r["success"] for recs in full.values() for r in recs)
    assert summarize(read_records(paths[("ddcg", "test")]))["sr"] == 100.0

    # a killed run: one finished record and half a line
    path = tmp_path / "b" / "ddcg" / "test.jsonl"
    path.parent.mkdir(parents=True)
    first = read_records(paths[("ddcg", "test")])[0]
    path.write_text(json.dumps(first) + "\n" + '{"episode_id": "ep-1", "succ')
    resumed = run_jobs([("ddcg", "test")], episodes, SPEC, tmp_path / "b", task_runner="sequential")
    again = [strip_times(r) for r in read_records(resumed[("ddcg", "test")])]
    assert again == full[("ddcg", "test")]


def test_episode_seed_is_stable_and_distinct():
    assert episode_seed(0, "ddcg", "ep-1") == episode_seed(0, "ddcg", "ep-1")
    assert episode_seed(0, "ddcg", "ep-1") != episode_seed(0, "lid", "ep-1")


def test_threads_task_runner_through_prefect(tmp_path, episodes, fake_components):
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness():
        paths = run_jobs([("lid", "test")], episodes, SPEC, tmp_path, task_runner="threads", workers=2, chunk_size=1)
    assert len(read_records(paths[("lid", "test")])) == 3
