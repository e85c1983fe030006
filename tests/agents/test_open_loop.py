"""The open-loop program methods: ProgPrompt's assertions and recovery, Tree-Planner's tree, backtracking and
deciding, with the planner's programs and with the program writer's class-named ones."""

import pytest
from tests.agents.agent_fakes import EXPERT, N_CANDIDATES, ScriptedPlanner, ev_params, make_episode, short

from pipeline.agents.open_loop import ProgPromptAgent, TreePlannerAgent
from pipeline.agents.registry import make_agent
from pipeline.agents.rollout import rollout

PROGRAM = ["walk plate", "grab plate", "walk microwave", "open microwave", "putin plate microwave"]


@pytest.fixture
def episode(apartment1):
    return make_episode(apartment1)


class ScriptedWriter:
    """A program writer that writes the given programs (round robin) and records how it was asked."""

    def __init__(self, *programs):
        self.programs = [list(p) for p in programs]
        self.calls = []

    def write(self, goal_text, observation, goal_classes, objects, *, n=1, temperature=None, top_p=1.0, seed=0):
        self.calls.append({"n": n, "temperature": temperature, "top_p": top_p, "objects": objects})
        return [self.programs[i % len(self.programs)] for i in range(n)]


def _sent(rec):
    return [s.action for s in rec.step_records if s.action]


def test_progprompt_asserts_the_state_its_line_needs(episode):
    """The original's programs assert e.g. ('microwave' is 'closed') else close('microwave') before an open."""
    program = [EXPERT[2], EXPERT[3], EXPERT[3]]  # walk to the microwave, open it, open it again
    rec = rollout(episode, ProgPromptAgent(ScriptedPlanner(program=program)), max_steps=70, seed=0)
    assert [s.action for s in rec.step_records if s.action] == [
        EXPERT[2],
        EXPERT[3],
        "[CLOSE] <microwave> (297)",
        EXPERT[3],
    ]
    assert rec.n_sent == rec.n_executed == 4
    assert "assert(microwave(297) is closed) failed; recovery: close microwave(297)" in rec.step_records[2].reason


def test_progprompt_runs_one_program_open_loop_and_its_assertions_recover(episode):
    # the program forgets to walk to the plate and to open the microwave
    program = [EXPERT[1], EXPERT[2], EXPERT[4]]
    planner = ScriptedPlanner(program=program)
    rec = rollout(episode, ProgPromptAgent(planner), max_steps=70, seed=0)
    assert rec.success and rec.n_sent == rec.n_executed == 5 and rec.planner_calls == 1
    reasons = [s.reason for s in rec.step_records]
    assert "assert(close to plate(2001)) failed; recovery: walk plate(2001)" in reasons[0]
    assert "assert(microwave(297) is opened) failed; recovery: open microwave(297)" in reasons[3]

    bare = rollout(episode, ProgPromptAgent(ScriptedPlanner(program=program), assertions=False), max_steps=70, seed=0)
    assert not bare.success and bare.stop_reason == "plan_end" and bare.n_sent == 3 and bare.any_failure


def test_progprompt_assertion_recovery_does_not_loop(episode):
    # grab a plate we cannot reach after a recovery that fails: each assertion fires once per line
    program = ["[GRAB] <microwave> (297)"]
    rec = rollout(episode, ProgPromptAgent(ScriptedPlanner(program=program)), max_steps=70, seed=0)
    assert rec.stop_reason == "plan_end" and rec.n_sent == 2  # walk (recovery), then the line itself


# these tests' plan sampling (the agent has no defaults; params.yaml's, 0.8 and 0.95, are read by
# test_tree_planner_samples_the_written_plans_as_the_params_say)
TREE = dict(temperature=1.0, top_p=1.0, restore_on_backtrack=True)


def test_tree_planner_tries_the_sibling_when_a_child_fails(episode):
    bad = "[GRAB] <microwave> (297)"
    planner = ScriptedPlanner(table={(): [(bad, -0.1), (EXPERT[0], -0.2)], (short(bad),): [("done", 0.0)]})
    agent = TreePlannerAgent(planner, **TREE, n_plans=6, n_candidates=2)
    rec = rollout(episode, agent, max_steps=70, seed=1)
    first, second = rec.step_records[0], rec.step_records[1]
    assert first.action == bad and first.outcome == "failed" and not second.restored and second.action == EXPERT[0]
    assert rec.success and rec.n_sent == len(EXPERT) + 1


def test_tree_planner_backtracks_to_an_earlier_fork_by_restoring_the_snapshot(episode):
    detour, bad = "[WALK] <kitchen_counter> (230)", "[GRAB] <microwave> (297)"
    table = {
        (): [(detour, -0.1), (EXPERT[0], -1.0)],
        (short(detour),): [(bad, 0.0)],
        (short(detour), short(bad)): [("done", 0.0)],
    }
    agent = TreePlannerAgent(ScriptedPlanner(table=table), **TREE, n_plans=8, n_candidates=2)
    rec = rollout(episode, agent, max_steps=70, seed=0)
    assert [s.action for s in rec.step_records[:3]] == [detour, bad, EXPERT[0]]
    assert rec.step_records[1].outcome == "failed" and rec.step_records[2].restored
    assert "backtracked" in rec.step_records[2].reason
    assert rec.success and rec.n_sent == len(EXPERT) + 2


def test_tree_planner_without_restoring_re_samples_then_stops(episode):
    detour, bad = "[WALK] <kitchen_counter> (230)", "[GRAB] <microwave> (297)"
    table = {(): [(detour, 0.0)], (short(detour),): [(bad, 0.0)], (short(detour), short(bad)): [("done", 0.0)]}
    agent = TreePlannerAgent(
        ScriptedPlanner(table=table),
        **{**TREE, "restore_on_backtrack": False},
        n_plans=2,
        n_candidates=1,
        max_replans=1,
    )
    rec = rollout(episode, agent, max_steps=70, seed=0)
    assert rec.stop_reason == "tree_exhausted" and not any(s.restored for s in rec.step_records)


def test_tree_planner_grounded_decider_asks_the_planner_at_a_fork(episode):
    detour = "[WALK] <kitchen_counter> (230)"
    planner = ScriptedPlanner(table={(): [(detour, -0.1), (EXPERT[0], -0.1)]})
    agent = TreePlannerAgent(planner, **TREE, n_plans=8, n_candidates=2, decider="planner")
    rec = rollout(episode, agent, max_steps=70, seed=0)
    assert rec.success and any(p.verdict == "decider" for p in rec.step_records[0].proposals)


def test_progprompt_runs_the_written_program_grounded_by_class(episode):
    writer = ScriptedWriter(PROGRAM)
    rec = rollout(episode, ProgPromptAgent(ScriptedPlanner(), writer=writer), max_steps=70, seed=0)
    assert rec.success and _sent(rec) == EXPERT and rec.planner_calls == 1
    assert "plate" in writer.calls[0]["objects"] and "microwave" in writer.calls[0]["objects"]


def test_progprompt_asserts_a_put_whose_object_is_not_in_hand_before_grounding_it(episode):
    writer = ScriptedWriter(["walk microwave", "open microwave", "putin plate microwave"])
    rec = rollout(episode, ProgPromptAgent(ScriptedPlanner(), writer=writer), max_steps=70, seed=0)
    assert _sent(rec) == [EXPERT[2], EXPERT[3], EXPERT[0], EXPERT[1], EXPERT[4]] and rec.success
    assert "assert(plate in hands) failed; recovery: walk plate; grab plate" in rec.step_records[2].reason


def test_progprompt_skips_a_written_line_that_does_not_parse_or_ground_without_a_step(episode):
    writer = ScriptedWriter(["walk unicorn", "fly plate", *PROGRAM])
    rec = rollout(episode, ProgPromptAgent(ScriptedPlanner(), writer=writer), max_steps=70, seed=0)
    assert rec.success and _sent(rec) == EXPERT
    assert "line 0 skipped: no unicorn in the apartment" in rec.step_records[0].reason
    assert "line 1 skipped: unknown verb 'fly'" in rec.step_records[0].reason


def test_tree_planner_merges_the_written_plans_shared_prefixes(episode):
    writer = ScriptedWriter(PROGRAM, PROGRAM[:2] + ["walk kitchen_counter"], PROGRAM[:1] + ["walk microwave"])
    agent = TreePlannerAgent(ScriptedPlanner(), **TREE, n_candidates=N_CANDIDATES, n_plans=3, writer=writer)
    rollout(episode, agent, max_steps=70, seed=0)
    (walk_plate,) = agent._root.children
    assert walk_plate.cand.text == "walk plate" and walk_plate.support == 3
    assert [(c.cand.text, c.support) for c in walk_plate.children] == [("grab plate", 2), ("walk microwave", 1)]
    assert [c.cand.text for c in walk_plate.children[0].children] == ["walk microwave", "walk kitchen_counter"]


def test_tree_planner_discards_a_written_plan_naming_a_class_the_apartment_lacks(episode):
    agent = TreePlannerAgent(
        ScriptedPlanner(),
        **TREE,
        n_candidates=N_CANDIDATES,
        n_plans=2,
        writer=ScriptedWriter(PROGRAM, ["walk unicorn"]),
    )
    rec = rollout(episode, agent, max_steps=1, seed=0)
    assert [c.cand.text for c in agent._root.children] == ["walk plate"]
    assert [p.verdict for p in rec.step_records[0].proposals] == ["sampled", "discarded"]


def test_tree_planner_takes_the_next_branch_after_a_written_action_fails(episode):
    bad = ["walk plate", "grab microwave"]
    agent = TreePlannerAgent(
        ScriptedPlanner(), **TREE, n_candidates=N_CANDIDATES, n_plans=3, writer=ScriptedWriter(bad, bad, PROGRAM)
    )
    rec = rollout(episode, agent, max_steps=70, seed=0)
    assert _sent(rec)[:3] == [EXPERT[0], "[GRAB] <microwave> (297)", EXPERT[1]]
    assert rec.step_records[1].outcome == "failed" and rec.success


def test_tree_planner_backtracks_a_written_plan_by_restoring_the_state(episode):
    detour = ["walk kitchen_counter", "grab microwave"]
    agent = TreePlannerAgent(
        ScriptedPlanner(), **TREE, n_candidates=N_CANDIDATES, n_plans=3, writer=ScriptedWriter(detour, detour, PROGRAM)
    )
    rec = rollout(episode, agent, max_steps=70, seed=0)
    assert _sent(rec)[:3] == ["[WALK] <kitchen_counter> (230)", "[GRAB] <microwave> (297)", EXPERT[0]]
    assert rec.step_records[2].restored and rec.success


def test_tree_planner_samples_the_written_plans_as_the_params_say(episode):
    writer = ScriptedWriter(PROGRAM)
    ev = ev_params(tree_planner_plans=3, tree_planner_temperature=0.8, tree_planner_top_p=0.95)
    agent = make_agent("tree_planner", ScriptedPlanner(), {}, ev, n_candidates=N_CANDIDATES, program_writer=writer)
    assert rollout(episode, agent, max_steps=70, seed=0).success
    assert {k: writer.calls[0][k] for k in ("n", "temperature", "top_p")} == {"n": 3, "temperature": 0.8, "top_p": 0.95}


@pytest.mark.parametrize("method", ["progprompt", "tree_planner"])
def test_the_local_backend_without_a_program_writer_is_refused_by_name(method):
    planner = ScriptedPlanner()
    planner.name = "local"
    with pytest.raises(ValueError, match="program writer"):
        make_agent(method, planner, {}, ev_params(), n_candidates=N_CANDIDATES)
