"""The runner on real (tiny) checkpoints loaded through `runner.components()`, as `evaluate` loads them: a
trained planner and the three trained critics, not the constant fakes the other runner tests patch in."""

import pytest

from pipeline.evaluation import runner
from pipeline.evaluation.runner import EvalSpec, run_jobs
from pipeline.planners.local import LocalPlanner, PromptFormat, demonstrations, train_local_planner
from pipeline.records import read_records
from pipeline.text import render_critic_input
from tests.critics.critic_fakes import trained_critics
from tests.evaluation.test_runner import strip_times
from tests.fixtures import kitchen_episode
from tests.params_helpers import section
from tests.training_helpers import one_training_thread


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    episodes = [kitchen_episode(1, "a"), kitchen_episode(2, "b")]
    planner_dir = tmp_path_factory.mktemp("planner")
    params = section(
        "planner.local", n_layer=2, n_head=2, n_embd=64, epochs=60, batch_size=8, learning_rate=3e-3, max_length=256
    )
    with one_training_thread():
        examples = demonstrations(episodes, PromptFormat.from_params(params))
        train_local_planner(examples, examples[:4], params, planner_dir)
    critics = trained_critics(tmp_path_factory)
    return EvalSpec(
        section("planner.backend", type="local").model_dump(),
        str(planner_dir),
        2,
        {"feasibility": str(critics["cf"]), "quality": str(critics["cq"]), "dgap": str(critics["dgap"])},
        # C_F's bar near 0: the tiny C_F is not calibrated either, and the episodes should take steps
        section("evaluation", max_steps=6, steps_per_expert_step=None, feasibility_threshold=0.01).model_dump(),
        tau=0.0,  # the tiny C_Q's scores are not calibrated: let it pass, the point is that it is called
        beta=1.0,
        scoring=section("critics.scoring", num_threads=None).model_dump(),
    )


def test_components_load_each_checkpoint_under_its_name(spec):
    runner._COMPONENTS.clear()
    planner, critics = runner.components(spec)
    assert isinstance(planner, LocalPlanner) and planner.meta["config"]["n_embd"] == 64
    assert {name: str(c.path) for name, c in critics.items()} == spec.critic_dirs
    assert {name: c.kind for name, c in critics.items()} == {k: k for k in ("feasibility", "quality", "dgap")}
    ep = kitchen_episode(1)
    _, obs = ep.make_env()
    texts = [render_critic_input(ep.goal_text, obs, [], a) for a in ("walk microwave(297)", "grab plate(901)")]
    p = critics["feasibility"].p_feasible(texts)
    assert ((p > 0) & (p < 1)).all()
    assert critics["quality"].score(texts).shape == critics["dgap"].score(texts).shape == (2,)


def test_ddcg_runs_on_the_loaded_checkpoints_and_reruns_to_the_same_records(spec, tmp_path):
    runner._COMPONENTS.clear()
    rows = {"test": [kitchen_episode(1, f"ep-{i}").to_row() for i in range(2)]}
    first = read_records(
        run_jobs([("ddcg", "test")], rows, spec, tmp_path / "a", task_runner="sequential")[("ddcg", "test")]
    )
    assert len(first) == 2
    assert all(r["planner_calls"] > 0 and r["critic_calls"] > 0 and r["steps"] > 0 for r in first), [
        {k: r[k] for k in ("planner_calls", "critic_calls", "steps", "stop_reason", "agent_errors")} for r in first
    ]
    assert {r["run_key"] for r in first} == {runner.run_key(spec)}
    runner._COMPONENTS.clear()  # loaded afresh: the same checkpoints decide the same episodes
    again = read_records(
        run_jobs([("ddcg", "test")], rows, spec, tmp_path / "b", task_runner="sequential")[("ddcg", "test")]
    )
    assert [strip_times(r) for r in again] == [strip_times(r) for r in first]
