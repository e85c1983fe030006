"""LID as its authors evaluated it: the policy's action is checked before it is sent, the beam is tried in order,
and a random valid walk is drawn when nothing passes."""

import pytest
from tests.agents.agent_fakes import EXPERT, ScriptedPlanner, ev_params, make_episode, short

from pipeline.agents.lid_checked import LIDCheckedAgent
from pipeline.agents.registry import make_agent
from pipeline.agents.rollout import rollout

PUTIN = "[PUTIN] <plate> (2001) <microwave> (297)"  # before the microwave is open: refused
AT_OPEN = tuple(short(a) for a in EXPERT[:3])
AT_GRAB = tuple(short(a) for a in EXPERT[:1])


@pytest.fixture
def episode(apartment1):
    return make_episode(apartment1)


def test_a_refused_top_proposal_is_replaced_by_the_first_beam_candidate_that_passes(episode):
    planner = ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1), ("done", -0.5), (EXPERT[3], -1.0)]})
    rec = rollout(episode, LIDCheckedAgent(planner, n_candidates=3), max_steps=20, seed=0)
    assert rec.success and rec.n_sent == rec.n_executed == len(EXPERT)  # the refused putin was never sent
    step = rec.step_records[3]
    assert [p.verdict for p in step.proposals] == ["infeasible", "duplicate", "chosen"]  # the stop was dropped
    assert step.stops_dropped == 1 and step.candidates_considered == 2


def test_the_plain_lm_policy_sends_the_refused_action_and_loops(episode):
    planner = ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1), (EXPERT[3], -1.0)]})
    rec = rollout(episode, make_agent("lid", planner, {}, ev_params()), max_steps=20, seed=0)
    assert not rec.success and rec.stop_reason == "step_limit"


def test_a_walk_to_an_object_already_close_is_refused(episode):
    # after walking to the plate, walking to it again is what LID's check skips (`ignore_walk`)
    planner = ScriptedPlanner(table={AT_GRAB: [(EXPERT[0], -0.1), (EXPERT[1], -1.0)]})
    rec = rollout(episode, LIDCheckedAgent(planner, n_candidates=2), max_steps=20, seed=0)
    assert rec.success and rec.n_sent == len(EXPERT)
    assert rec.step_records[1].proposals[0].verdict == "infeasible"


def test_when_nothing_passes_a_random_feasible_walk_is_sent(episode):
    planner = ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1)]})
    agent = LIDCheckedAgent(planner, n_candidates=2)
    rec = rollout(episode, agent, max_steps=6, seed=0)
    step = rec.step_records[3]
    assert step.proposals[-1].verdict == "random_walk" and step.action.startswith("[WALK]") and step.executed
    assert step.fallback == "random_walk" and step.candidates_considered == 1  # the walk is the fallback
    assert rec.n_sent == rec.n_executed  # nothing refused was sent


def test_random_walks_follow_the_episode_seed(episode):
    planner = ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1)]})
    walks = [
        [s.action for s in rollout(episode, LIDCheckedAgent(planner, n_candidates=2), 8, seed).step_records[3:]]
        for seed in (0, 0, 1)
    ]
    assert walks[0] == walks[1] and walks[0] != walks[2]


def test_the_registry_gives_it_the_candidate_budget_as_its_beam():
    agent = make_agent("lid_checked", ScriptedPlanner(), {}, ev_params(candidate_budget=6), n_candidates=4)
    assert isinstance(agent, LIDCheckedAgent) and agent.n == 6
