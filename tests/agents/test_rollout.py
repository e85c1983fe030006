"""rollout: termination, step accounting, records, and a planner that misbehaves costing only steps."""

import json
from dataclasses import asdict

import pytest
from tests.agents.agent_fakes import (
    EXPERT,
    FlakyPlanner,
    ScriptedPlanner,
    TableQuality,
    TruthFeasibility,
    ddcg_kw,
    make_episode,
    ev_params,
)

from pipeline.records import EpisodeRecord
from pipeline.agents.registry import make_agent
from pipeline.agents.rollout import rollout
from pipeline.agents.open_loop import ProgPromptAgent
from pipeline.agents.lid import LIDAgent
from pipeline.agents.ddcg import DDCGAgent
from pipeline.env import VirtualHomeEnv


@pytest.fixture
def episode(apartment1):
    return make_episode(apartment1)


def test_lid_with_the_expert_reaches_the_goal_and_the_record_adds_up(episode):
    planner = ScriptedPlanner()
    rec = rollout(episode, LIDAgent(planner), max_steps=70, seed=0)
    assert rec.success and rec.stop_reason == "goal"
    assert rec.steps == rec.n_sent == rec.n_executed == len(EXPERT)
    assert not rec.any_failure and rec.failures_by_error_type == {}
    assert rec.planner_calls == len(EXPERT) and rec.tokens_in == 10 * len(EXPERT) and rec.tokens_out == 3 * len(EXPERT)
    assert [s.action for s in rec.step_records] == EXPERT
    assert rec.goal_progress == [1] and rec.method == "lid" and rec.split == "test"
    d = json.loads(json.dumps(asdict(rec)))  # JSON-serialisable as it is
    assert EpisodeRecord.from_dict(d).comparable() == rec.comparable()


def test_a_failed_action_costs_a_step_and_the_step_limit_ends_the_episode(episode):
    # a policy stuck on an infeasible action at the start: LID repeats it until the limit
    planner = ScriptedPlanner(table={(): [("[GRAB] <microwave> (297)", 0.0)]})
    rec = rollout(episode, LIDAgent(planner), max_steps=7, seed=0)
    assert not rec.success and rec.stop_reason == "step_limit"
    assert rec.steps == rec.n_sent == 7 and rec.n_executed == 0 and rec.any_failure
    assert rec.failures_by_error_type == {"afford": 7}
    assert all(
        s.outcome == "failed" and s.error_type == "afford" and "grabbable" in s.message for s in rec.step_records
    )


def test_an_open_loop_agents_stop_ends_the_episode_without_costing_a_step(episode):
    planner = ScriptedPlanner(plan=EXPERT[:2])  # a program of two actions
    rec = rollout(episode, ProgPromptAgent(planner), max_steps=70, seed=0)
    assert rec.stop_reason == "plan_end" and not rec.success
    assert rec.steps == 2 and len(rec.step_records) == 3 and rec.step_records[-1].outcome == "stop"
    assert not rec.step_records[-1].counts_as_step


def test_a_closed_loop_agent_that_hears_only_stops_spends_its_steps_to_the_limit(episode):
    planner = ScriptedPlanner(plan=EXPERT[:2])  # then "done" at every call, "not done" feedback or not
    rec = rollout(episode, LIDAgent(planner), max_steps=6, seed=0)
    assert rec.stop_reason == "step_limit" and rec.steps == 6 and rec.n_sent == 2
    assert rec.planner_errors == 4 and rec.stops_dropped == 8  # each lost step: a stop, asked again, a stop
    assert all("only_stop" in s.reason for s in rec.step_records[2:])


@pytest.mark.parametrize("fault,kind", [("raise", "exception"), ("garbage", "garbage"), ("empty", "no_answer")])
def test_a_planner_that_raises_or_returns_garbage_costs_that_step_only(episode, fault, kind):
    planner = FlakyPlanner({1: fault, 3: fault})
    rec = rollout(episode, LIDAgent(planner), max_steps=70, seed=0)
    assert rec.success and rec.planner_errors == 2
    assert rec.steps == len(EXPERT) + 2 and rec.n_sent == len(EXPERT)
    bad = [s for s in rec.step_records if s.outcome == "planner_error"]
    assert [s.step for s in bad] == [1, 3] and all(s.reason.startswith(kind) and s.action is None for s in bad)


def test_unparsable_text_is_an_infeasible_step_for_an_agent_without_critics(episode):
    rec = rollout(episode, LIDAgent(FlakyPlanner({0: "text"})), max_steps=70, seed=0)
    first = rec.step_records[0]
    assert first.outcome == "failed" and first.error_type == "parse" and first.proposals[0].verdict == "sent_unparsed"
    assert rec.success and rec.n_sent == len(EXPERT) + 1 and rec.failures_by_error_type == {"parse": 1}


def test_a_planner_that_always_raises_never_ends_the_run(episode):
    rec = rollout(episode, LIDAgent(FlakyPlanner({"all": "raise"})), max_steps=5, seed=0)
    assert rec.stop_reason == "step_limit" and rec.steps == 5 and rec.n_sent == 0 and rec.planner_errors == 5


def test_a_planner_that_hangs_past_its_timeout_costs_that_step(episode):
    planner = FlakyPlanner({0: "hang"}, hang_s=1.0)
    rec = rollout(episode, LIDAgent(planner, timeout_s=0.2), max_steps=70, seed=0)
    first = rec.step_records[0]
    assert first.outcome == "planner_error" and first.reason.startswith("timeout")
    assert rec.success and rec.planner_errors == 1


def test_a_critic_bug_is_recorded_as_an_agent_error_not_a_crash(episode):
    class Broken:
        def p_feasible(self, texts):
            raise ValueError("model file is corrupt")

    agent = DDCGAgent(ScriptedPlanner(), Broken(), TableQuality(), tau=7.0, beta=1.0, **ddcg_kw(n_candidates=1))
    rec = rollout(episode, agent, max_steps=3, seed=0)
    assert rec.agent_errors == 3 and rec.stop_reason == "step_limit"
    assert "corrupt" in rec.step_records[0].reason


@pytest.mark.parametrize("method", ["ddcg", "tree_planner", "dgap"])
def test_two_rollouts_with_the_same_seed_give_identical_records(apartment1, method):
    episode = make_episode(apartment1)
    # several equally probable candidates, so selection="sample" and plan sampling use the generator
    alt = [(EXPERT[0], -0.3), ("[WALK] <microwave> (297)", -0.3), ("[WALK] <kitchen_counter> (230)", -0.3)]
    params = ev_params(selection="sample")

    def run(seed):
        env = VirtualHomeEnv()
        critics = {
            "feasibility": TruthFeasibility(env),
            "quality": TableQuality(default=8.0),
            "dgap": TableQuality(default=8.0),
        }
        agent = make_agent(method, ScriptedPlanner(table={(): alt}), critics, params, tau=5.0, beta=1.0, n_candidates=3)
        return rollout(episode, agent, max_steps=30, seed=seed, env=env)

    a, b = run(3), run(3)
    assert a.comparable() == b.comparable()
    assert a.wall_seconds > 0 and "wall_seconds" not in a.comparable()
    assert json.dumps(a.comparable(), sort_keys=True) == json.dumps(b.comparable(), sort_keys=True)


def test_misconfigured_backend_stops_the_run(apartment1):
    """PlannerError (unreachable endpoint, unknown model, replay-only miss) is not a lost step."""
    import pytest

    from pipeline.agents.registry import make_agent
    from pipeline.agents.rollout import rollout
    from pipeline.planners.base import PlannerError
    from tests.agents.agent_fakes import ScriptedPlanner, ev_params, make_episode

    class Unreachable(ScriptedPlanner):
        def propose(self, ctx, n=1):
            raise PlannerError("http://127.0.0.1:9/v1: connection refused")

    with pytest.raises(PlannerError, match="connection refused"):
        rollout(make_episode(apartment1), make_agent("lid", Unreachable(), {}, ev_params()), 10, 0)


def test_failure_memory_keeps_refusals_until_an_action_executes():
    from pipeline.agents.base import FailureMemory
    from pipeline.env.environment import StepResult

    m = FailureMemory()
    refused = StepResult(
        action="[OPEN] <cup> (1)", executed=False, error_type="afford", message="<cup> (1) can not be opened"
    )
    m.update("k1", "open cup(1)", refused)
    m.update("k1", "open cup(1)", refused)  # the same refusal again: one line
    assert m.keys == {"k1"} and m.notes == ["failed: open cup(1): <cup> (1) can not be opened"]
    m.update("k2", "walk cup(1)", StepResult(action="[WALK] <cup> (1)", executed=True))
    assert m.keys == set() and m.notes == []
