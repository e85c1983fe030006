"""Resume and run_key, checked by what they decide: which episodes run again, and which records are kept."""

import dataclasses
import json

import pytest

import importlib
from pipeline.evaluation import runner
from pipeline.evaluation.runner import run_jobs
from pipeline.records import read_records
from tests.evaluation.test_runner import SPEC, strip_times

JOB = ("ddcg", "test")
rollout_module = importlib.import_module("pipeline.agents.rollout")  # the package re-exports the function by that name


@pytest.fixture
def runs(monkeypatch):
    """The episode ids rolled out, in order (run_episodes looks `rollout` up at each call)."""
    seen = []
    real = rollout_module.rollout

    def counting(ep, *args, **kwargs):
        seen.append(ep.episode_id)
        return real(ep, *args, **kwargs)

    monkeypatch.setattr(rollout_module, "rollout", counting)
    return seen


def test_resume_skips_finished_episodes_and_keeps_their_records(tmp_path, episodes, fake_components, runs):
    full = read_records(run_jobs([JOB], episodes, SPEC, tmp_path / "a", task_runner="sequential")[JOB])
    assert runs == ["ep-0", "ep-1", "ep-2"]
    runs.clear()
    # a finished record of this run, marked so that a rerun of its episode would show
    path = tmp_path / "b" / "ddcg" / "test.jsonl"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({**full[0], "sentinel": "from the first run"}) + "\n")
    got = read_records(run_jobs([JOB], episodes, SPEC, tmp_path / "b", task_runner="sequential")[JOB])
    assert runs == ["ep-1", "ep-2"]
    assert [r["episode_id"] for r in got] == ["ep-0", "ep-1", "ep-2"]
    assert got[0]["sentinel"] == "from the first run"
    assert [strip_times(r) for r in got[1:]] == [strip_times(r) for r in full[1:]]


def test_a_run_killed_after_its_first_chunk_resumes_to_the_uninterrupted_records(
    tmp_path, episodes, fake_components, runs, monkeypatch
):
    expected = read_records(run_jobs([JOB], episodes, SPEC, tmp_path / "whole", task_runner="sequential")[JOB])
    runs.clear()
    counting = rollout_module.rollout

    def killed_in_the_second_chunk(ep, *args, **kwargs):
        if ep.episode_id == "ep-1":
            raise KeyboardInterrupt  # what a kill looks like from inside: the chunk never returns
        return counting(ep, *args, **kwargs)

    monkeypatch.setattr(rollout_module, "rollout", killed_in_the_second_chunk)
    with pytest.raises(KeyboardInterrupt):
        run_jobs([JOB], episodes, SPEC, tmp_path / "cut", chunk_size=1, task_runner="sequential")
    assert [r["episode_id"] for r in read_records(tmp_path / "cut" / "ddcg" / "test.jsonl")] == ["ep-0"]
    monkeypatch.setattr(rollout_module, "rollout", counting)
    runs.clear()
    got = read_records(run_jobs([JOB], episodes, SPEC, tmp_path / "cut", chunk_size=1, task_runner="sequential")[JOB])
    assert runs == ["ep-1", "ep-2"]
    assert [strip_times(r) for r in got] == [strip_times(r) for r in expected]


def test_run_key_follows_a_critic_checkpoints_bytes(tmp_path):
    d = tmp_path / "critic_f"
    d.mkdir()
    (d / "critic_head.safetensors").write_bytes(b"one")
    spec = dataclasses.replace(SPEC, critic_dirs={"feasibility": str(d)})
    key = runner.run_key(spec)
    assert runner.run_key(spec) == key
    (d / "critic_head.safetensors").write_bytes(b"two")  # retrained at the same path
    assert runner.run_key(spec) != key


@pytest.mark.parametrize("field", ["candidate_budget", "max_steps", "seed"])
def test_run_key_follows_the_outcome_deciding_evaluation_keys(field):
    changed = dataclasses.replace(SPEC, evaluation={**SPEC.evaluation, field: SPEC.evaluation[field] + 1})
    assert runner.run_key(changed) != runner.run_key(SPEC)


def test_resume_redoes_records_of_another_candidate_budget(tmp_path, episodes, fake_components, runs):
    run_jobs([JOB], episodes, SPEC, tmp_path, task_runner="sequential")
    runs.clear()
    other = dataclasses.replace(
        SPEC, evaluation={**SPEC.evaluation, "candidate_budget": SPEC.evaluation["candidate_budget"] + 1}
    )
    got = read_records(run_jobs([JOB], episodes, other, tmp_path, task_runner="sequential")[JOB])
    assert runs == ["ep-0", "ep-1", "ep-2"] and {r["run_key"] for r in got} == {runner.run_key(other)}
