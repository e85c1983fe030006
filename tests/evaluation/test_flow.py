"""How the `tune` stage picks tau and beta from validation scores."""

from pathlib import Path

import pytest

from pipeline.evaluation.flow import best_setting


def test_sr_first_then_goal_progress_then_the_preferred_end():
    assert best_setting({5.0: (10.0, 20.0), 8.0: (20.0, 5.0)}, "low") == 8.0  # SR decides
    assert best_setting({5.0: (0.0, 20.0), 8.0: (0.0, 35.0)}, "low") == 8.0  # SR ties: goal progress decides
    assert best_setting({4.0: (0.0, 20.0), 6.0: (0.0, 20.0), 8.0: (0.0, 20.0)}, "low") == 4.0  # full tie: loosest
    assert best_setting({1.0: (5.0, 20.0), 4.0: (5.0, 20.0)}, "high") == 4.0


def test_the_tuned_cf_threshold_reaches_the_agents_spec():
    from pipeline.evaluation.flow import make_spec
    from tests.params_helpers import default_params

    p = default_params()
    assert make_spec(p, "m", {}, 5.0, 1.0).evaluation["feasibility_threshold"] == p.evaluation.feasibility_threshold
    assert make_spec(p, "m", {}, 5.0, 1.0, feasibility_threshold=0.7).evaluation["feasibility_threshold"] == 0.7


def test_the_spec_takes_every_tuned_value_from_the_tuning_report():
    from pipeline.evaluation.flow import spec_from_tuning
    from tests.params_helpers import default_params

    p = default_params()
    tuning = {"tau": 6.5, "beta": 4.0, "dgap_threshold": 3.5, "feasibility_threshold": 0.7, "validation_sr": 20.0}
    spec = spec_from_tuning(p, "m", {"quality": "q"}, tuning)
    assert (spec.tau, spec.beta, spec.dgap_threshold, spec.evaluation["feasibility_threshold"]) == (6.5, 4.0, 3.5, 0.7)
    assert spec.critic_dirs == {"quality": "q"} and spec.planner_dir == "m"
    older = spec_from_tuning(p, "m", {}, {"tau": 6.5, "beta": 4.0})  # a report from before the C_F threshold was tuned
    assert older.dgap_threshold is None
    assert older.evaluation["feasibility_threshold"] == p.evaluation.feasibility_threshold


def test_cf_threshold_grid_values_must_be_probabilities():
    import pytest

    from tests.params_helpers import section

    with pytest.raises(ValueError, match="feasibility_threshold_grid"):
        section("evaluation", feasibility_threshold_grid=[0.5, 1.5])
    with pytest.raises(ValueError, match="feasibility_threshold_grid"):
        section("evaluation", feasibility_threshold_grid=[])


@pytest.mark.parametrize("task_runner", ["sequential", "threads"])
def test_tune_flow_searches_each_grid_in_turn(tmp_path, apartment1, monkeypatch, task_runner):
    """The tune stage over fake components: DDCG's settings from C_Q's score percentiles, beta_grid and the C_F
    grid; DGAP's from its own score's percentiles; the result and the curve are written, with no stop bar in
    either. With a task runner, every setting runs on the tune flow's one pool: no setting starts a pool of its
    own."""
    import json

    import pandas as pd
    from tests.prefect_harness import prefect_harness

    import numpy as np

    from pipeline.evaluation import flow, runner
    from pipeline.evaluation.flow import tune_flow
    from tests.params_helpers import default_params
    from tests.agents.agent_fakes import ScriptedPlanner, make_episode
    from tests.evaluation.test_runner import ConstantCritic

    class Spread(ConstantCritic):  # C_Q scores 1..9 by the candidate's number, DGAP 0..8
        def __init__(self, offset):
            self.offset = offset

        def score(self, texts):
            return np.array([float(t.split("#")[-1]) + self.offset if "#" in t else 9.0 for t in texts])

    fakes = {"feasibility": ConstantCritic(), "quality": Spread(0.0), "dgap": Spread(-1.0)}
    monkeypatch.setattr(runner, "components", lambda spec: (ScriptedPlanner(), fakes))
    monkeypatch.setattr(flow, "components", runner.components)
    data = tmp_path / "critic_data"
    data.mkdir()
    pd.DataFrame(
        {"text": [f"candidate #{i}" for i in range(1, 10)] + ["impossible #0"], "feasible": [1] * 9 + [0]}
    ).to_parquet(data / "validation.parquet")
    pools = []
    make = runner.make_task_runner
    monkeypatch.setattr(runner, "make_task_runner", lambda *a: pools.append(a) or make(*a))
    episodes = tmp_path / "episodes"
    episodes.mkdir()
    pd.DataFrame([make_episode(apartment1, episode_id=f"val-{i}").to_row() for i in range(2)]).to_parquet(
        episodes / "validation.parquet"
    )
    p = default_params()
    p = p.model_copy(
        update={
            "evaluation": p.evaluation.model_copy(
                update=dict(
                    threshold_percentiles=[25.0, 50.0],
                    beta_grid=[1.0, 4.0],
                    feasibility_threshold_grid=[0.5],
                    validation_episodes=2,
                    task_runner=task_runner,
                    max_steps=20,
                )
            )
        }
    )
    with prefect_harness():
        result = tune_flow(
            p,
            str(episodes),
            "unused",
            {},
            str(data),
            str(tmp_path / "records"),
            str(tmp_path / "tuning.json"),
            str(tmp_path / "curve.csv"),
        )
    curve = pd.read_csv(tmp_path / "curve.csv")
    ddcg, dgap = curve[curve.method == "ddcg"], curve[curve.method == "dgap"]
    assert (
        set(ddcg.tau) == {0.0, 3.0, 5.0}
        and set(ddcg.beta) == {1.0, 4.0}
        and set(ddcg.feasibility_threshold) == {0.5, 0.6}
    )
    # C_Q's percentiles of the feasible candidates' 1..9; DGAP's of all ten, 0..8 (its infeasible one: clipped to 0)
    assert set(dgap.tau) == {0.0, 1.25, 3.5}
    assert result["threshold_grids"]["tau"]["values"] == {"none": 0.0, "p25": 3.0, "p50": 5.0}
    assert "stop_tau" not in curve.columns and not any("stop" in k for k in result)
    assert (curve.sr == 100.0).all()  # the scripted planner solves every episode and the critics pass all
    # every setting ties: the loosest thresholds and the larger beta win
    assert (result["tau"], result["beta"], result["feasibility_threshold"], result["dgap_threshold"]) == (
        0.0,
        4.0,
        0.5,
        0.0,
    )
    assert json.loads((tmp_path / "tuning.json").read_text())["validation_sr"] == 100.0
    # with a pool, the searches ran on the tune flow's own; sequential: one job list per search (tau's, beta's,
    # C_F's with DGAP's), not one per setting
    assert len(pools) == (0 if task_runner == "threads" else 3) and len(curve) == 3 + 1 + 1 + 3


def test_an_episode_subset_is_spread_over_the_splits_blocks():
    """Novel Tasks is written as 50 longer conjunctions, then 50 held-out pairs: 30 of it take 15 of each."""
    from pipeline.evaluation.flow import spread

    split = ["longer"] * 50 + ["pair"] * 50
    picked = spread(split, 30)
    assert len(picked) == 30 and picked.count("longer") == picked.count("pair") == 15
    assert spread(list(range(10)), 4) == [0, 2, 5, 7]  # in file order, no repeats
    assert spread(list(range(5)), None) == spread(list(range(5)), 9) == list(range(5))


def test_evaluate_gives_the_open_loop_methods_the_program_writer_under_local(tmp_path, apartment1, monkeypatch):
    """Under the `local` backend ProgPrompt and Tree-Planner run on the program writer the flow names; under
    `openai` the planner writes their programs (a scripted planner in place of the chat model). `more` jobs run
    too, into their own records."""
    import json

    import pandas as pd
    from tests.prefect_harness import prefect_harness

    from pipeline.evaluation import runner
    from pipeline.evaluation.flow import MoreJobs, evaluate_flow
    from tests.agents.agent_fakes import ScriptedPlanner, make_episode
    from tests.agents.test_open_loop import PROGRAM, ScriptedWriter
    from tests.evaluation.test_runner import ConstantCritic
    from tests.params_helpers import default_params

    local, chat = ScriptedPlanner(), ScriptedPlanner()
    local.name = "local"
    critics = {k: ConstantCritic() for k in ("feasibility", "quality", "dgap")}
    monkeypatch.setattr(
        runner, "components", lambda spec: (local if spec.planner_backend["type"] == "local" else chat, critics)
    )
    asked = []
    monkeypatch.setattr(runner, "_WRITERS", {"models/writer": ScriptedWriter(PROGRAM)})
    real = runner.program_writer
    monkeypatch.setattr(runner, "program_writer", lambda spec: asked.append(spec.program_writer_dir) or real(spec))
    episodes = tmp_path / "episodes"
    episodes.mkdir()
    pd.DataFrame([make_episode(apartment1, episode_id="t-0").to_row()]).to_parquet(episodes / "in_distribution.parquet")
    pd.DataFrame([make_episode(apartment1, episode_id="v-0").to_row()]).to_parquet(episodes / "validation.parquet")
    (tmp_path / "tuning.json").write_text(json.dumps({"tau": 5.0, "beta": 1.0, "dgap_threshold": 3.0}))
    methods = ["lid", "progprompt", "tree_planner"]
    for backend in ("local", "openai"):
        p = default_params(
            planner={"backend": {"type": backend}},
            evaluation={"task_runner": "sequential", "episodes_per_split": None, "tree_planner_plans": 1},
        )
        with prefect_harness():
            out = evaluate_flow(
                p,
                methods,
                ["in_distribution"],
                str(episodes),
                "unused",
                {},
                str(tmp_path / "tuning.json"),
                str(tmp_path / backend),
                program_writer_dir="models/writer",
                more=[MoreJobs(["lid"], ["validation"], str(episodes), {}, str(tmp_path / backend / "more"))],
            )
        assert out.pop("lid/validation") == str(tmp_path / backend / "more" / "lid" / "validation.jsonl")
        assert sorted(k.split("/")[0] for k in out) == sorted(methods)
        solved = {
            m: json.loads(Path(out[f"{m}/in_distribution"]).read_text().splitlines()[0])["success"] for m in methods
        }
        assert solved == {m: True for m in methods}
    assert asked == ["models/writer"] * 4  # progprompt and tree_planner, once per backend (openai's: None)
