"""The expert's next action against the planner's proposals, on states rebuilt from a record (hand-built episode:
a plate to put in the microwave; the planner replays the expert's own plan unless told otherwise)."""

import copy

import pytest

from pipeline.agents.lid import LIDAgent
from pipeline.agents.rollout import rollout
from pipeline.reports.expert_agreement import expert_agreement, expert_agreements, replayed_states
from pipeline.env import VirtualHomeEnv
from pipeline.tasks.expert import expert_plan_from
from tests.agents.agent_fakes import ScriptedPlanner, make_episode, short

PUTIN = "[PUTIN] <plate> (2001) <microwave> (297)"


@pytest.fixture
def episode(apartment1):
    return make_episode(apartment1)


@pytest.fixture
def plan(episode):
    env = VirtualHomeEnv()
    episode.make_env(env)
    return expert_plan_from(episode, env)


def record(episode, planner, max_steps=12):
    return rollout(episode, LIDAgent(planner), max_steps, seed=0).to_dict()


def test_a_perfect_planner_agrees_on_every_state(episode, plan):
    got = expert_agreement([record(episode, ScriptedPlanner(plan))], {episode.episode_id: episode})
    assert got["states"] == len(plan) and got["expert_top1_pct"] == 100.0 and got["dead_ends"] == 0


def test_states_after_a_refused_action_are_counted_with_the_unchanged_state(episode, plan):
    # putin before opening: refused every time, the state never changes, the expert says open each time
    k = next(i for i, a in enumerate(plan) if a.startswith("[OPEN]"))
    at_open = tuple(short(a) for a in plan[:k])
    rec = record(episode, ScriptedPlanner(plan, table={at_open: [(PUTIN, 0.0)]}), max_steps=6)
    got = expert_agreement([rec], {episode.episode_id: episode})
    assert got["states"] == 6 and got["expert_top1_pct"] == pytest.approx(100 * k / 6)


def test_the_expert_among_the_first_calls_proposals(episode, plan):
    rec = record(episode, ScriptedPlanner(plan))
    step = rec["step_records"][1]
    right = dict(step["proposals"][0])
    step["proposals"] = [{**right, "action": PUTIN, "text": "putin"}, right]
    step["proposals"].append({**right, "attempt": 1, "action": "[WALK] <kitchen> (201)"})  # a later call: not counted
    got = expert_agreement([rec], {episode.episode_id: episode})
    n = len(plan)
    assert got["expert_top1_pct"] == pytest.approx(100 * (n - 1) / n) and got["expert_in_first_k_pct"] == 100.0
    assert got["proposals_per_state"] == pytest.approx((n + 1) / n)


def test_a_record_that_does_not_replay_to_its_outcome_is_an_error(episode, plan):
    rec = copy.deepcopy(record(episode, ScriptedPlanner(plan)))
    rec["step_records"][-1]["action"] = "[WALK] <bathroom> (11)"  # the last step is not the one that was sent
    with pytest.raises(ValueError, match="did not end where the record says"):
        list(replayed_states(episode, rec, VirtualHomeEnv()))


def test_chunks_over_processes_add_up_to_the_one_process_result(episode, plan):
    k = next(i for i, a in enumerate(plan) if a.startswith("[OPEN]"))
    at_open = tuple(short(a) for a in plan[:k])
    good = record(episode, ScriptedPlanner(plan))
    stuck = record(episode, ScriptedPlanner(plan, table={at_open: [(PUTIN, 0.0)]}), max_steps=6)
    jobs = {"a/x": [good, stuck, good], "b/x": [stuck]}
    episodes = {episode.episode_id: episode}
    one = {name: expert_agreement(recs, episodes) for name, recs in jobs.items()}
    assert one["a/x"] != one["b/x"]  # the jobs differ, so a mixed-up merge would show
    assert expert_agreements(jobs, episodes, workers=2, chunk=1) == one


def test_cq_and_the_planner_ranking_the_experts_action_among_the_scored_candidates(episode, plan):
    """On step 1 the expert's action and a detour both carry a score: C_Q puts the detour first there and the
    planner the expert; on step 2 the expert is scored alone (not ranked); the other steps carry no score."""
    rec = copy.deepcopy(record(episode, ScriptedPlanner(plan)))
    one, two = rec["step_records"][1], rec["step_records"][2]
    right = dict(one["proposals"][0])
    one["proposals"] = [
        {**right, "quality": 6.0, "logprob": -0.1, "verdict": "chosen"},
        {**right, "action": "[WALK] <kitchen> (201)", "quality": 8.0, "logprob": -2.0, "verdict": "not_chosen"},
        {**right, "action": "[WALK] <bathroom> (11)", "quality": 9.5, "verdict": "over_budget"},  # not considered
    ]
    two["proposals"] = [{**two["proposals"][0], "quality": 9.0}]
    got = expert_agreement([rec], {episode.episode_id: episode})
    assert got["ranked_states"] == 1
    assert got["cq_expert_top1_pct"] == 0.0 and got["planner_expert_top1_pct"] == 100.0
    one["proposals"][0]["quality"] = 8.0  # a tie counts against the expert
    assert expert_agreement([rec], {episode.episode_id: episode})["cq_expert_top1_pct"] == 0.0
    one["proposals"][0]["quality"] = 8.5
    assert expert_agreement([rec], {episode.episode_id: episode})["cq_expert_top1_pct"] == 100.0


def test_candidates_as_short_as_the_experts_count_for_cq_and_the_planner(episode, plan):
    """Step 1 (the expert walks to the plate): a detour through the dining room costs a step, a walk to the
    microwave does not. Step 0 (the expert walks into the dining room, a room walk): a walk to the bedroom costs
    one, a walk straight to the plate is shorter than the expert's own action, so it counts as short."""
    rec = copy.deepcopy(record(episode, ScriptedPlanner(plan)))
    zero, one = rec["step_records"][0], rec["step_records"][1]
    assert (zero["action"], one["action"]) == ("[WALK] <dining_room> (201)", "[WALK] <plate> (2001)")
    right = dict(one["proposals"][0])
    detour = {**right, "action": "[WALK] <dining_room> (201)", "quality": 8.0, "logprob": -2.0}
    one["proposals"] = [{**right, "quality": 6.0, "logprob": -0.1}, detour]
    episodes = {episode.episode_id: episode}
    got = expert_agreement([rec], episodes)
    assert got["ranked_states"] == 1 and got["room_walk_ranked"] == 0
    assert got["expert_sole_shortest_pct"] == 100.0
    assert got["cq_shortest_top1_pct"] == 0.0 and got["planner_shortest_top1_pct"] == 100.0
    assert got["cq_shortest_top1_other_pct"] == 0.0 and got["cq_shortest_top1_room_walk_pct"] is None
    detour["action"] = "[WALK] <microwave> (297)"  # as short: C_Q's top is not the expert's, yet a shortest one
    got = expert_agreement([rec], episodes)
    assert got["cq_expert_top1_pct"] == 0.0 and got["cq_shortest_top1_pct"] == 100.0
    assert got["expert_sole_shortest_pct"] == 0.0

    rec = copy.deepcopy(record(episode, ScriptedPlanner(plan)))
    zero = rec["step_records"][0]
    right = dict(zero["proposals"][0])
    bedroom = {**right, "action": "[WALK] <bedroom> (67)", "quality": 7.0, "logprob": -2.0}
    zero["proposals"] = [{**right, "quality": 5.0, "logprob": -0.1}, bedroom]
    got = expert_agreement([rec], episodes)
    assert got["room_walk_ranked"] == 1 and got["cq_shortest_top1_room_walk_pct"] == 0.0
    assert got["cq_shortest_top1_other_pct"] is None
    bedroom["action"] = "[WALK] <plate> (2001)"
    assert expert_agreement([rec], episodes)["cq_shortest_top1_room_walk_pct"] == 100.0
