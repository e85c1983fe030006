"""The evaluation runner: records per episode, resume after a kill, same records on rerun."""

import json
import os

import pytest

from prefect import task

from pipeline.records import TIME_FIELDS
from pipeline.evaluation import runner
from pipeline.evaluation.runner import EvalSpec, episode_seed, run_jobs
from pipeline.records import read_records
from pipeline.reports.tables import summarize
from tests.evaluation.eval_fakes import ConstantCritic  # noqa: F401 (tests/evaluation/test_flow.py imports it here)
from tests.params_helpers import section


def strip_times(rec: dict) -> dict:
    rec = {k: v for k, v in rec.items() if k not in TIME_FIELDS}
    rec["step_records"] = [{k: v for k, v in s.items() if k not in TIME_FIELDS} for s in rec.get("step_records", [])]
    return rec


EVALUATION = section("evaluation", max_steps=20).model_dump()  # every key: the schema has no defaults
SPEC = EvalSpec({}, "unused", 2, {}, EVALUATION, tau=7.0, beta=1.0)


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


def test_one_work_unit_runs_the_same_episodes_for_every_method_still_to_run(tmp_path, episodes, monkeypatch):
    """Methods share a process per chunk of episodes (so the planner's cache serves a state two methods reach);
    a method that already finished some episodes is not asked to run them again."""
    calls = []
    monkeypatch.setattr(
        runner,
        "run_methods",
        lambda spec, methods, rows, key: (
            calls.append((list(methods), [r["episode_id"] for r in rows]))
            or [
                (
                    m,
                    [
                        {"episode_id": r["episode_id"], "run_key": key, "episode_hash": runner.episode_hash(r)}
                        for r in rows
                    ],
                )
                for m in methods
            ]
        ),
    )
    done = tmp_path / "ddcg" / "test.jsonl"
    done.parent.mkdir(parents=True)
    row = episodes["test"][0]
    done.write_text(
        json.dumps({"episode_id": "ep-0", "run_key": runner.run_key(SPEC), "episode_hash": runner.episode_hash(row)})
        + "\n"
    )
    run_jobs([("lid", "test"), ("ddcg", "test")], episodes, SPEC, tmp_path, chunk_size=2, task_runner="sequential")
    assert calls == [(["lid"], ["ep-0"]), (["lid", "ddcg"], ["ep-1", "ep-2"])]


def test_methods_with_records_apart_share_work_units(tmp_path, episodes, fake_components, monkeypatch):
    """Table 2's methods and the ablations write to their own folders and still run in one unit per chunk."""
    calls, real = [], runner.run_methods
    monkeypatch.setattr(
        runner, "run_methods", lambda spec, ms, rows, key: calls.append(list(ms)) or real(spec, ms, rows, key)
    )
    dirs = {"lid": tmp_path / "main", "lid_checked": tmp_path / "ablations"}
    paths = run_jobs(list((m, "test") for m in dirs), episodes, SPEC, dirs, chunk_size=3, task_runner="sequential")
    assert calls == [["lid", "lid_checked"]]
    assert paths[("lid", "test")] == tmp_path / "main" / "lid" / "test.jsonl"
    assert paths[("lid_checked", "test")] == tmp_path / "ablations" / "lid_checked" / "test.jsonl"
    assert all(len(read_records(p)) == 3 for p in paths.values())
    assert not (tmp_path / "main" / "lid_checked").exists() and not (tmp_path / "ablations" / "lid").exists()


@pytest.mark.parametrize("task_runner", ["sequential", "threads"])
def test_groups_of_jobs_with_their_own_specs_run_as_one_list_in_order(
    tmp_path, episodes, fake_components, monkeypatch, task_runner
):
    """`run_groups`: each group's units under its own spec and run key, into its own records, the first group's
    units submitted before the second's (tune's settings, evaluate's validation run after the test splits)."""
    from tests.prefect_harness import prefect_harness

    calls, real = [], runner.run_methods
    monkeypatch.setattr(
        runner, "run_methods", lambda spec, ms, rows, key: calls.append(spec.tau) or real(spec, ms, rows, key)
    )
    other = EvalSpec({}, "unused", 2, {}, EVALUATION, tau=3.0, beta=1.0)
    groups = [
        runner.JobGroup(SPEC, [("ddcg", "test")], episodes, tmp_path / "a"),
        runner.JobGroup(other, [("ddcg", "test")], episodes, tmp_path / "b"),
    ]
    with prefect_harness():
        found = runner.run_groups(groups, chunk_size=3, task_runner=task_runner, workers=1)
    assert calls == [SPEC.tau, other.tau]  # one unit each, the first group's first
    assert [p[("ddcg", "test")] for p in found] == [tmp_path / g / "ddcg" / "test.jsonl" for g in "ab"]
    for spec, paths in zip((SPEC, other), found):
        recs = read_records(paths[("ddcg", "test")])
        assert len(recs) == 3 and {r["run_key"] for r in recs} == {runner.run_key(spec)}


def test_episode_seed_is_stable_and_distinct():
    assert episode_seed(0, "ddcg", "ep-1") == episode_seed(0, "ddcg", "ep-1")
    assert episode_seed(0, "ddcg", "ep-1") != episode_seed(0, "lid", "ep-1")


def test_threads_task_runner_through_prefect(tmp_path, episodes, fake_components):
    from tests.prefect_harness import prefect_harness

    with prefect_harness():
        paths = run_jobs([("lid", "test")], episodes, SPEC, tmp_path, task_runner="threads", workers=2, chunk_size=1)
    assert len(read_records(paths[("lid", "test")])) == 3


def test_dask_task_runner_on_a_local_cluster(tmp_path, episodes, fake_components):
    """`evaluation.task_runner: dask` with `dask_address`: a cluster started here takes the episodes
    (in-process workers, so the fake planner patched into this process is the one they run)."""
    from distributed import LocalCluster
    from tests.prefect_harness import prefect_harness

    expected = read_records(
        run_jobs([("lid", "test")], episodes, SPEC, tmp_path / "seq", task_runner="sequential")[("lid", "test")]
    )
    with (
        LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster,
        prefect_harness(),
    ):
        paths = run_jobs(
            [("lid", "test")],
            episodes,
            SPEC,
            tmp_path / "dask",
            task_runner="dask",
            dask_address=cluster.scheduler_address,
            chunk_size=1,
        )
    got = read_records(paths[("lid", "test")])
    assert [strip_times(r) for r in got] == [strip_times(r) for r in expected]


def test_records_of_another_run_are_redone_not_resumed(tmp_path, episodes, fake_components):
    import dataclasses

    first = read_records(
        run_jobs([("lid", "test")], episodes, SPEC, tmp_path, task_runner="sequential")[("lid", "test")]
    )
    assert {r["run_key"] for r in first} == {runner.run_key(SPEC)}
    other = dataclasses.replace(SPEC, tau=5.0)  # e.g. tune chose another tau
    again = read_records(
        run_jobs([("lid", "test")], episodes, other, tmp_path, task_runner="sequential")[("lid", "test")]
    )
    assert len(again) == 3 and {r["run_key"] for r in again} == {runner.run_key(other)} != {runner.run_key(SPEC)}
    # a rebuilt episode under the same id is redone too
    changed = {"test": [dict(episodes["test"][0], seed=99), *episodes["test"][1:]]}
    redo = read_records(
        run_jobs([("lid", "test")], changed, other, tmp_path, task_runner="sequential")[("lid", "test")]
    )
    assert [r["episode_hash"] for r in redo] == [runner.episode_hash(r) for r in changed["test"]]


@pytest.mark.parametrize("field", ["planner_dir", "program_writer_dir"])
def test_run_key_follows_checkpoint_bytes_not_episode_counts(tmp_path, field):
    import dataclasses

    d = tmp_path / "model"
    d.mkdir()
    (d / "model.safetensors").write_bytes(b"one")
    spec = dataclasses.replace(SPEC, **{field: str(d)})
    key = runner.run_key(spec)
    assert (
        runner.run_key(dataclasses.replace(spec, evaluation={**spec.evaluation, "episodes_per_split": 5, "workers": 4}))
        == key
    )
    (d / "model.safetensors").write_bytes(b"two")  # a retrained model at the same path
    assert runner.run_key(spec) != key


def test_run_key_follows_the_code(tmp_path, monkeypatch):
    """Records written by other code are not resumed: DVC reruns a stage when its code changed."""
    code = tmp_path / "pipeline"
    (code / "agents").mkdir(parents=True)
    (code / "agents" / "ddcg.py").write_text("TAU = 1\n")
    monkeypatch.setattr(runner, "CODE_ROOT", code)
    key = runner.run_key(SPEC)
    assert runner.run_key(SPEC) == key
    (code / "agents" / "ddcg.py").write_text("TAU = 2\n")
    assert runner.run_key(SPEC) != key


def test_step_limit_grows_with_the_expert_plan(tmp_path, episodes, fake_components):
    """steps_per_expert_step: an episode gets max(max_steps, ceil(factor x expert length)) steps, recorded."""
    ev = section("evaluation", max_steps=20, steps_per_expert_step=1.5)
    assert ev.step_limit(10) == 20 and ev.step_limit(14) == 21 and ev.step_limit(30) == 45
    assert section("evaluation", max_steps=20, steps_per_expert_step=None).step_limit(30) == 20
    expert_len = len(runner.Episode.from_row(episodes["test"][0]).expert_plan)
    spec = EvalSpec(
        {}, "unused", 2, {}, {**EVALUATION, "max_steps": 1, "steps_per_expert_step": 2.0}, tau=7.0, beta=1.0
    )
    recs = read_records(
        run_jobs([("lid", "test")], episodes, spec, tmp_path, task_runner="sequential")[("lid", "test")]
    )
    assert {r["max_steps"] for r in recs} == {2 * expert_len}


def test_every_ablation_runs_through_the_runner(tmp_path, episodes, fake_components):
    """Table 3's rows, ours included: the ddcg_oracle rows build their oracle critics from the simulator."""
    from pipeline.methods import ABLATIONS

    assert {"ddcg_no_sim", "ddcg_oracle", "ddcg_oracle_cf", "ddcg_oracle_cq"} <= set(ABLATIONS)
    paths = run_jobs([(m, "test") for m in ABLATIONS], episodes, SPEC, tmp_path, task_runner="sequential")
    for (method, _), path in paths.items():
        recs = read_records(path)
        assert [r["method"] for r in recs] == [method] * 3 and all(r["success"] for r in recs), method
        assert all(r["agent_errors"] == 0 for r in recs)


@task(persist_result=False)
def _api_url_seen_by_the_worker():
    return os.environ.get("PREFECT_API_URL")


def test_process_workers_use_the_flows_prefect_api_not_their_own():
    """A worker spawned inside `api_shared_with_workers` is pointed at the flow's server (without it, each
    worker started an ephemeral server of its own); outside it the variable is unset again."""
    from prefect import flow
    from prefect.client.orchestration import get_client
    from prefect.task_runners import ProcessPoolTaskRunner

    from tests.prefect_harness import prefect_harness

    @flow(task_runner=ProcessPoolTaskRunner(max_workers=1), persist_result=False)
    def probe():
        with get_client(sync_client=True) as client:
            mine = str(client.api_url)
        with runner.api_shared_with_workers():
            fut = _api_url_seen_by_the_worker.submit()
        return mine, fut.result()

    assert "PREFECT_API_URL" not in os.environ
    with prefect_harness():
        mine, seen = probe()
    assert seen == mine and "PREFECT_API_URL" not in os.environ


def test_a_pool_without_a_worker_count_is_refused():
    import pytest

    from pipeline.evaluation.runner import make_task_runner

    with pytest.raises(ValueError, match="evaluation.workers"):
        make_task_runner("processes", None)
    assert make_task_runner("sequential", None) is None  # no pool: no count needed
