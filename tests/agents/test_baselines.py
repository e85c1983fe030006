"""The Table 2 baselines: each reaches the goal with a perfect scripted planner, and each one's
distinguishing mechanism (feedback, assertions, tree backtracking, decomposition) does what it says."""

import pytest
from tests.agents.agent_fakes import (
    N_CANDIDATES,
    ev_params,
    EXPERT,
    MICROWAVE_ON,
    PLATE_IN_MICROWAVE,
    ScriptedPlanner,
    TableQuality,
    TruthFeasibility,
    make_episode,
    short,
)

from pipeline.agents.registry import METHODS, make_agent
from pipeline.agents.rollout import rollout
from pipeline.agents.baselines import InnerMonologueAgent, MLDTAgent, _subgoal_order
from pipeline.env import VirtualHomeEnv

PUTIN = "[PUTIN] <plate> (2001) <microwave> (297)"
AT_OPEN = tuple(short(a) for a in EXPERT[:3])


@pytest.fixture
def episode(apartment1):
    return make_episode(apartment1)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_reaches_the_goal_with_a_perfect_planner(episode, method):
    env = VirtualHomeEnv()
    critics = {
        "feasibility": TruthFeasibility(env),
        "quality": TableQuality(default=9.0),
        "dgap": TableQuality(default=9.0),
    }
    agent = make_agent(method, ScriptedPlanner(), critics, ev_params(), tau=7.0, beta=1.0, n_candidates=N_CANDIDATES)
    rec = rollout(episode, agent, max_steps=70, seed=0, env=env)
    assert rec.method == method
    assert rec.success and rec.stop_reason == "goal" and rec.n_sent == rec.n_executed == len(EXPERT)


def test_inner_monologue_feeds_the_simulator_failure_back(episode):
    def reconsider(ctx):
        return [(EXPERT[3], 0.0)] if any(f.startswith("failed:") for f in ctx.feedback) else None

    planner = ScriptedPlanner(table={AT_OPEN: [(PUTIN, 0.0)]}, on_feedback=reconsider)
    rec = rollout(episode, InnerMonologueAgent(planner, n_candidates=4, exclude_failed=False), max_steps=70, seed=0)
    assert rec.success and rec.n_sent == len(EXPERT) + 1 and rec.failures_by_error_type == {"afford": 1}
    fb = rec.step_records[4].feedback
    assert len(fb) == 1 and fb[0].startswith("failed: putin plate(2001) microwave(297): ") and "not open" in fb[0]
    assert rec.step_records[5].feedback == []  # cleared once an action executed


def test_inner_monologue_skips_a_failed_action_for_a_policy_that_cannot_read_feedback(episode):
    planner = ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1), (EXPERT[3], -1.0)]})  # ignores feedback
    rec = rollout(episode, InnerMonologueAgent(planner, n_candidates=2), max_steps=70, seed=0)
    assert rec.success and rec.n_sent == len(EXPERT) + 1
    assert [p.verdict for p in rec.step_records[4].proposals] == ["repeat", "chosen"]
    lid = rollout(episode, make_agent("lid", planner, {}, ev_params()), max_steps=20, seed=0)
    assert not lid.success and lid.stop_reason == "step_limit"  # the LM policy alone repeats its failure


def test_dgap_rejects_with_one_undifferentiated_feedback(episode):
    detour = "[WALK] <bathroom> (1)"
    planner = ScriptedPlanner(
        table={(): [(detour, -0.1), (PUTIN, -0.2)]}, on_feedback=lambda ctx: None if ctx.history else [(EXPERT[0], 0.0)]
    )
    dgap = TableQuality({short(detour): 4.0, short(PUTIN): 2.0}, default=9.0)
    agent = make_agent("dgap", planner, {"dgap": dgap}, ev_params(), dgap_threshold=6.0, beta=1.0, n_candidates=2)
    rec = rollout(episode, agent, max_steps=70, seed=0)
    assert rec.step_records[0].feedback == [
        "low score (4.0 < 6): walk bathroom(1)",
        "low score (2.0 < 6): putin plate(2001) microwave(297)",
    ]
    assert rec.rejected_cq >= 2 and rec.rejected_cf == 0
    assert rec.success  # the putin is scored 2.0 at the end too: the fallback sends the best rejected


@pytest.mark.parametrize("beta,expected", [(1.0, 0), (0.5, 1)])
def test_dgap_chooses_by_ddcgs_eq3_with_its_one_score_and_ddcgs_beta(episode, beta, expected):
    """a: log pi -0.1, score 7; b: log pi -3, score 9. Eq. 3 takes a at beta 1 (6.9 > 6.0) and b at 0.5
    (13.9 < 15.0), the same choice DDCG makes with those numbers as C_Q's."""
    a, b = "[WALK] <kitchen_counter> (230)", EXPERT[0]
    table = {(): [(a, -0.1), (b, -3.0)]}
    scores = TableQuality({short(a): 7.0, short(b): 9.0})
    dgap = make_agent(
        "dgap",
        ScriptedPlanner(table=table),
        {"dgap": scores},
        ev_params(),
        dgap_threshold=5.0,
        beta=beta,
        n_candidates=2,
    )
    env = VirtualHomeEnv()
    critics = {"feasibility": TruthFeasibility(env), "quality": scores}
    ddcg = make_agent("ddcg", ScriptedPlanner(table=table), critics, ev_params(), tau=5.0, beta=beta, n_candidates=2)
    assert rollout(episode, dgap, max_steps=1, seed=0).step_records[0].action == (a, b)[expected]
    assert rollout(episode, ddcg, max_steps=1, seed=0, env=env).step_records[0].action == (a, b)[expected]


def test_mldt_gives_the_planner_one_sub_goal_at_a_time_in_task_order(apartment1):
    # goal written switch-on first; MLDT places the plate first, then switches the microwave on
    episode = make_episode(apartment1, predicates=(MICROWAVE_ON, PLATE_IN_MICROWAVE))
    assert _subgoal_order(episode.goal) == [PLATE_IN_MICROWAVE, MICROWAVE_ON]
    plans = {
        PLATE_IN_MICROWAVE.text(): EXPERT,
        MICROWAVE_ON.text(): ["[WALK] <microwave> (297)", "[SWITCHON] <microwave> (297)"],
    }
    planner = ScriptedPlanner(plan=[], plans_by_goal=plans)
    rec = rollout(episode, MLDTAgent(planner), max_steps=70, seed=0)
    assert rec.success and rec.n_sent == rec.n_executed == 7
    goals = [s.goal_text for s in rec.step_records]
    assert goals == [PLATE_IN_MICROWAVE.text()] * 5 + [MICROWAVE_ON.text()] * 2
    assert all(call[1] != episode.goal_text for call in planner.calls)  # never the whole goal


def test_mldt_never_ends_the_episode_at_the_planners_stop(apartment1):
    """EPISODE_END: a stop under the first sub-goal is dropped; the episode runs to its step limit."""
    episode = make_episode(apartment1, predicates=(PLATE_IN_MICROWAVE, MICROWAVE_ON))
    plans = {
        PLATE_IN_MICROWAVE.text(): [],
        MICROWAVE_ON.text(): ["[WALK] <microwave> (297)", "[SWITCHON] <microwave> (297)"],
    }
    planner = ScriptedPlanner(plan=[], plans_by_goal=plans)
    rec = rollout(episode, MLDTAgent(planner), max_steps=3, seed=0)
    assert rec.stop_reason == "step_limit" and rec.n_sent == 0 and rec.goal_progress == [0, 0]
    assert {call[1] for call in planner.calls} == {PLATE_IN_MICROWAVE.text()} and rec.stops_dropped == 6
