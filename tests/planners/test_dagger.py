"""DAgger for the local policy: states from the policy's own rollouts, labelled by the expert, added to the data;
the kept round is the one validation scores best; prompts render alike in training and online."""

import json

import pytest

from pipeline.env.actions import Action
from pipeline.planners.base import PlannerContext
from pipeline.agents.visits import policy_success, visited_states
from pipeline.planners.dagger import aggregate, train_with_dagger, union
from pipeline.planners.local import LocalPlanner, PromptFormat, demonstrations, policy_prompt
from pipeline.tasks.replay import expert_steps
from tests.fixtures import KITCHEN, MICROWAVE, kitchen_episode
from tests.params_helpers import section
from tests.planners.bad_policy import RandomPlanner
from tests.training_helpers import one_training_thread

EPISODES = [kitchen_episode(1, "a"), kitchen_episode(2, "b"), kitchen_episode(1, "c", into="table")]


def test_replayed_states_are_the_states_the_rollout_decided_in():
    ep = EPISODES[1]
    states = visited_states(ep, RandomPlanner(0), 12, 0)
    assert len(states) >= 2
    for a, b in zip(states, states[1:]):  # the history grows by the executed actions only
        assert b.context.history[: len(a.context.history)] == a.context.history


def test_one_round_adds_labelled_states_the_expert_never_visits():
    fmt = PromptFormat()
    demos = demonstrations(EPISODES, fmt)
    new, stats = aggregate(RandomPlanner(1), EPISODES, fmt, lambda n: 12, seed=0, visit=visited_states)
    assert stats["expert_failures"] == 0
    assert stats["visited_states"] == len(new) + stats["dead_ends"] and len(new) > 0
    unseen = {e.prompt for e in new} - {e.prompt for e in demos}
    assert unseen  # states off the expert's path
    merged = union(demos, new)
    assert len(merged) > len(demos) and merged[: len(demos)] == demos
    assert len(union(merged, merged)) == len(merged)


def test_labels_on_the_experts_own_path_are_its_next_actions():
    """Labelling a state the expert itself passes through gives the expert's action there."""
    from pipeline.planners.dagger import VisitedState, expert_labels

    from pipeline.tasks.expert import expert_plan

    ep = kitchen_episode(2, "d")
    ep.expert_plan = expert_plan(ep)  # the fixture's hand-written plan is not the expert's
    visited = [
        VisitedState(
            ep, s.env.state, PlannerContext(ep.goal, ep.goal_text, s.observation, s.history, [], ep.goal_classes())
        )
        for s in expert_steps(ep)  # the state is read while the replay stands at it
    ]
    assert expert_labels(visited, PromptFormat()) == demonstrations([ep], PromptFormat())


def test_labels_off_the_experts_path_are_planned_from_the_state_not_read_off_the_plan():
    """On the expert's own path its next action and the plan's step at that index are the same action; off it they
    differ, and the label must be the expert's next action from the state the policy left it in."""
    from pipeline.env.parser import parse_action
    from pipeline.planners.dagger import VisitedState, expert_labels
    from pipeline.planners.local import training_example
    from pipeline.tasks.expert import expert_plan
    from pipeline.text import short_action

    ep = kitchen_episode(2, "e")
    ep.expert_plan = expert_plan(ep)
    walk_in = f"[WALK] <dining_room> ({KITCHEN})"
    walk_mw, open_mw, close_mw = (f"[{v}] <microwave> ({MICROWAVE})" for v in ("WALK", "OPEN", "CLOSE"))
    grab = {p: f"[GRAB] <plate> ({p})" for p in (901, 902)}
    putin = {p: f"[PUTIN] <plate> ({p}) <microwave> ({MICROWAVE})" for p in (901, 902)}
    assert ep.expert_plan == [walk_in, walk_mw, open_mw, grab[901], grab[902], putin[901], putin[902]]
    detours = [  # (what the policy did, the expert's next action from there by hand)
        # closed the microwave again: open it again (the plan's step at this history length, plan[4], is grab 902)
        ([walk_in, walk_mw, open_mw, close_mw], open_mw),
        # took plate 902 first, the microwave still closed: open it (plan[3] is grab plate(901))
        ([walk_in, "[WALK] <plate> (902)", grab[902]], open_mw),
        # both plates in, 902 first: the goal holds, so the stop word (the plan has no plan[7])
        ([walk_in, walk_mw, open_mw, grab[902], grab[901], putin[902], putin[901]], None),
    ]
    visited, expected = [], []
    for actions, label in detours:
        env, _ = ep.make_env()
        for line in actions:
            assert env.step(parse_action(line)).executed, line
        history = [short_action(parse_action(line)) for line in actions]
        ctx = PlannerContext(ep.goal, ep.goal_text, env.observe(), history, [], ep.goal_classes())
        visited.append(VisitedState(ep, env.state, ctx))
        expected.append(training_example(ctx, label and parse_action(label), PromptFormat()))
    assert expert_labels(visited, PromptFormat()) == expected


@pytest.fixture(scope="module")
def dagger_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("dagger") / "planner"
    params = section(
        "planner.local",
        n_layer=1,
        n_head=2,
        n_embd=32,
        epochs=3,
        batch_size=8,
        max_length=256,
        history_shown=None,
        visited_rooms=True,
        dagger=section(
            "planner.local.dagger", rounds=1, episodes_per_round=2, epochs=1, validation_episodes=2
        ).model_dump(),
    )
    fmt = PromptFormat.from_params(params)
    with one_training_thread():
        meta = train_with_dagger(
            demonstrations(EPISODES, fmt),
            demonstrations(EPISODES, fmt)[:4],
            EPISODES,
            EPISODES[:2],
            params,
            lambda n: 8,
            2,
            out,
            visit=visited_states,
            score=policy_success,
        )
    return out, meta


def test_dagger_keeps_the_round_validation_scores_best(dagger_run):
    out, meta = dagger_run
    rounds = meta["dagger"]["rounds"]
    assert [r["round"] for r in rounds] == [0, 1]
    assert rounds[1]["examples"] >= rounds[0]["examples"]
    assert rounds[1]["aggregation"]["labelled"] > 0
    best = max(rounds, key=lambda r: (r["validation"]["successes"], r["validation"]["goal_progress"], -r["round"]))
    assert meta["dagger"]["kept_round"] == best["round"]
    on_disk = json.loads((out / "planner_meta.json").read_text())
    assert on_disk["dagger"]["kept_round"] == best["round"]
    assert not (out.parent / "planner.rounds").exists()  # the other rounds are not left behind


def test_history_and_memory_render_the_same_for_training_and_online(dagger_run):
    out, _ = dagger_run
    planner = LocalPlanner(out)
    assert planner.prompt_format == PromptFormat(history_shown=None, visited_rooms=True)
    ep = EPISODES[1]
    *_, last = expert_steps(ep, include_final=False)
    assert len(last.history) > 4  # more than the default window, so the whole history shows
    ctx = PlannerContext(ep.goal, ep.goal_text, last.observation, last.history, [], ep.goal_classes())
    trained_on = [e for e in demonstrations([ep], planner.prompt_format) if e.target == _anon_target(ctx, last.action)]
    online, _ = policy_prompt(ctx, planner.prompt_format)
    assert online in {e.prompt for e in trained_on}
    assert "visited: " in online and online.count(" ; ") == len(last.history) - 1


def _anon_target(ctx: PlannerContext, action: Action) -> str:
    from pipeline.planners.local import training_example

    return training_example(ctx, action, PromptFormat(None, True)).target
