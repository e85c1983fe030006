"""The expert: it solves every generated episode, fails loudly naming the episode, and its plans
are close to the shortest ones on small episodes."""

import pytest

from pipeline.env.environment import GraphPatch
from pipeline.env.goals import Goal, Predicate
from pipeline.tasks.episode import Episode
from pipeline.tasks.expert import ExpertError, expert_plan, shortest_plan_length, verify_plan
from tests.tasks.build_helpers import build_both
from pipeline.tasks.generator import SPLITS, load_apartment
from pipeline.tasks.splits import load_split
from tests.params_helpers import section


@pytest.fixture(scope="module")
def built(tmp_path_factory, scenes_dir, prefect):
    out = tmp_path_factory.mktemp("expert_build")
    params = section(
        "episodes",
        apartment_dir=str(scenes_dir),
        seed=3,
        n_train=10,
        n_validation=3,
        n_in_distribution=3,
        n_novel_scenes=4,
        n_novel_tasks=4,
        shortest_plan_episodes=3,
    )
    metrics = build_both(params, out, out / "metrics.json")
    return out, metrics


def test_every_expert_plan_of_a_small_build_reaches_its_goal(built):
    episodes_dir, metrics = built
    n = 0
    for s in SPLITS:
        d = "episodes" if s in ("train", "validation") else "test_episodes"
        for ep in load_split(episodes_dir / d / f"{s}.parquet"):
            assert ep.expert_plan and len(ep.expert_plan) < 70  # LID's step limit
            verify_plan(ep)
            n += 1
    assert metrics["expert_success_rate"] == 1.0 and metrics["expert_plans_replayed"] == n
    pl, test_pl = metrics["plan_length"]["all"], metrics["test_metrics"]["plan_length"]["all"]
    assert pl["n"] + test_pl["n"] == n and pl["min"] <= pl["mean"] <= pl["max"]


def test_shortest_plan_gap_is_reported_and_never_negative(built):
    gaps = built[1]["shortest_plan_gap"]
    assert gaps["episodes"] >= 1 and gaps["solved"] + gaps["budget_exhausted"] == gaps["episodes"]
    # at least one small episode is solved, so the gap below is always checked (not under an `if`)
    assert gaps["solved"] >= 1, gaps
    assert gaps["gap"]["min"] >= 0, gaps


def _episode(
    apartment1, goal: Goal, objects: list[tuple[str, str, int]], states: dict[int, list[str]], room: int
) -> Episode:
    """A hand-made episode: objects (class, INSIDE/ON, destination id) on apartment 1."""
    apt = load_apartment(apartment1)
    patch = GraphPatch()
    for k, (cls, rel, dest) in enumerate(objects):
        i = apt.max_id + 1 + k
        patch.add_nodes.append(
            {
                "id": i,
                "class_name": cls,
                "category": "placable_objects",
                "properties": ["GRABBABLE", "MOVABLE"],
                "states": [],
            }
        )
        patch.add_edges += [
            {"from_id": i, "relation_type": rel, "to_id": dest},
            {"from_id": i, "relation_type": "INSIDE", "to_id": apt.room_of[dest]},
        ]
    patch.set_states.update(states)
    patch.remove_edges += [dict(e) for e in apt.char_edges]
    patch.add_edges.append({"from_id": apt.char_id, "relation_type": "INSIDE", "to_id": room})
    return Episode("hand_0001", apt.name, apt.path, patch, goal)


def test_expert_switches_off_opens_and_handles_closed_sources(apartment1):
    # apartment 1: microwave 297 and cupboard 229 in the dining room 201, table 107 in the bedroom 67
    goal = Goal(
        (
            Predicate("INSIDE", "microwave", 297, "food_cake", 2),
            Predicate("ON", "table", 107, "plate", 1),
            Predicate("SWITCHED_ON", "microwave", 297),
        )
    )
    ep = _episode(
        apartment1,
        goal,
        [("food_cake", "INSIDE", 229), ("food_cake", "ON", 230), ("plate", "INSIDE", 229)],
        {297: ["CLOSED", "ON"], 229: ["CLOSED"]},
        room=1,
    )
    plan = expert_plan(ep)
    verbs = [line.split("]")[0][1:] for line in plan]
    assert "SWITCHOFF" in verbs and verbs.index("SWITCHOFF") < verbs.index("OPEN")
    assert verbs[-1] == "SWITCHON"
    ep.expert_plan = plan
    verify_plan(ep)
    small = Episode("hand_0002", ep.apartment, ep.apartment_path, ep.patch, Goal(goal.predicates[1:2]))
    best = shortest_plan_length(small, budget=500)
    assert best is not None and 3 <= best <= len(expert_plan(small))  # open the cupboard, grab, put: at least 3


def test_expert_fails_loudly_naming_the_episode(apartment1):
    goal = Goal((Predicate("INSIDE", "microwave", 297, "food_cake", 3),))  # only two cakes exist
    ep = _episode(apartment1, goal, [("food_cake", "ON", 230), ("food_cake", "ON", 226)], {}, room=1)
    with pytest.raises(ExpertError, match="hand_0001.*only 2 free food_cake"):
        expert_plan(ep)


def test_verify_plan_rejects_a_broken_plan_naming_the_episode(apartment1):
    goal = Goal((Predicate("ON", "table", 107, "plate", 1),))
    ep = _episode(apartment1, goal, [("plate", "ON", 230)], {}, room=1)
    plan = expert_plan(ep)
    verify_plan(ep, plan)
    with pytest.raises(ExpertError, match="hand_0001"):
        verify_plan(ep, [line for line in plan if not line.startswith("[WALK]")])  # grabbing from afar fails
    with pytest.raises(ExpertError, match="hand_0001"):
        verify_plan(ep, plan[:-1])  # stops before the goal holds
    # the plate (bedroom table 107 is the target; the character starts in the bathroom) must be seen first
    with pytest.raises(ExpertError, match="cannot see"):
        verify_plan(ep, [line for line in plan if "<dining_room>" not in line and "<bedroom>" not in line])


def test_expert_finishes_the_task_from_states_a_bad_policy_reaches(built):
    """Objects in hand (one or two), in the wrong place, containers left open, walks abandoned: from each
    such state of a random policy's rollouts, the expert's plan executes step by step and reaches the goal."""
    from pipeline.env.environment import VirtualHomeEnv
    from pipeline.agents.visits import visited_states
    from pipeline.tasks.expert import expert_plan_from
    from tests.planners.bad_policy import RandomPlanner

    from pipeline.tasks.expert import Unsolvable

    episodes_dir, _ = built
    env = VirtualHomeEnv()
    checked, two_held, one_held = 0, 0, 0
    for k, ep in enumerate(load_split(episodes_dir / "episodes" / "train.parquet")):
        ep.make_env(env)
        for v in visited_states(ep, RandomPlanner(k), 30, k)[::2]:
            env.restore(v.state)
            held = len(v.context.observation.holding)
            try:
                plan = expert_plan_from(ep, env)
            except Unsolvable:  # a real dead end (test below); every other state must be solved
                continue
            assert env.state is v.state  # planning leaves the state as it found it
            for line in plan:
                assert env.step(line).executed, (ep.episode_id, line)
            assert ep.goal.holds(env.state), ep.episode_id
            checked, two_held, one_held = checked + 1, two_held + (held == 2), one_held + (held == 1)
    assert checked >= 50 and two_held >= 10 and one_held >= 10, (checked, two_held, one_held)


def test_a_needed_object_put_inside_a_counter_is_a_dead_end_not_an_expert_failure():
    """The simulator lets a plate go INSIDE a closed kitchen counter that cannot be opened, and then refuses to
    grab it: with no other plate the goal is out of reach, which the expert says as `Unsolvable`."""
    from pipeline.tasks.expert import Unsolvable, expert_plan_from
    from tests.fixtures import COUNTER, KITCHEN, kitchen_episode

    ep = kitchen_episode(1, "trap")
    env, _ = ep.make_env()
    for line in (f"[WALK] <dining_room> ({KITCHEN})", "[WALK] <plate> (901)", "[GRAB] <plate> (901)"):
        assert env.step(line).executed
    assert expert_plan_from(ep, env)  # holding the plate: solvable
    assert env.step(f"[PUTIN] <plate> (901) <kitchen_counter> ({COUNTER})").executed
    assert not env.step("[GRAB] <plate> (901)").executed
    with pytest.raises(Unsolvable, match="trapped"):
        expert_plan_from(ep, env)
