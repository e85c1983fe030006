"""The fast paths of pipeline.env.fast_simulator give the simulator's own results: the same step results and the
same next states (edge maps, nodes, the whole graph) on expert plans and on random actions from their states."""

import random

import pytest

from pipeline.env import VirtualHomeEnv, fast_simulator
from pipeline.env.actions import Action
from pipeline.tasks.expert import expert_plan
from pipeline.tasks.generator import GoalPolicy, PlacementPolicy, episode_rng, generate_episode, load_apartment

VERBS = ("WALK", "GRAB", "OPEN", "CLOSE", "SWITCHON", "SWITCHOFF", "PUTIN", "PUTBACK", "TURNTO", "DRINK")


@pytest.fixture(scope="module")
def episodes(scenes_dir):
    out = []
    for k, name in enumerate(("TrimmedTestScene1_graph.json", "TrimmedTestScene2_graph.json")):
        apt = load_apartment(scenes_dir / name)
        for i in range(4):
            rng, ep = episode_rng(k, "train", i), None
            while ep is None:
                ep = generate_episode(
                    apt, rng, GoalPolicy(max_predicates=3), PlacementPolicy(), 3, f"f{k}_{i}", "train", 0
                )
            ep.expert_plan = expert_plan(ep)
            out.append(ep)
    return out


def state_of(state) -> tuple:
    """The state's maps, each set as a list in its iteration order (what the observation's lists follow)."""
    return (
        {k: list(v) for k, v in state._removed_edges_from.items()},
        {k: list(v) for k, v in state._new_edges_from.items()},
        {i: n.to_dict() for i, n in state._new_nodes.items()},
        state._script_objects,
    )


def outcomes(episodes, per_state: int = 6) -> list:
    """Per expert state: the expert's step and `per_state` random actions over the visible objects, simulated."""
    rng, env, out = random.Random(0), VirtualHomeEnv(), []
    for ep in episodes:
        obs = ep.make_env(env)[1]
        for line in ep.expert_plan:
            known = sorted(obs.known().items())
            tries = [line]
            for _ in range(per_state):
                verb = rng.choice(VERBS)
                args = tuple((n, i) for i, n in rng.sample(known, 2 if verb in ("PUTIN", "PUTBACK") else 1))
                tries.append(Action(verb, args))
            for a in tries:
                result, state = env.simulate(a)
                out.append((result, state_of(state), env.graph_dict() if a is line else None))
            env.step(line)
            obs = env.observe()
    return out


def fast_and_slow(run, *args) -> tuple:
    """run(*args) with the fast paths, then with the simulator's own code."""
    fast = run(*args)
    fast_simulator.uninstall()
    try:
        return fast, run(*args)
    finally:
        fast_simulator.install()


def test_the_same_steps_and_states_as_the_simulator_s_own_code(episodes):
    fast, slow = fast_and_slow(outcomes, episodes)
    assert len(fast) == len(slow) > 300
    assert sum(r.executed for r, _, _ in slow) > 100  # walks, grabs and opens that change the state
    for (rf, sf, gf), (rs, ss, gs) in zip(fast, slow):
        assert rf == rs
        assert sf == ss
        assert gf == gs


def walks_from_the_raw_graph(scene) -> list:
    """Walks to every room and to a few objects from the apartment's own graph, whose base edges include
    CLOSE edges into the character (an episode's patch has removed those already)."""
    env, out = VirtualHomeEnv(), []
    obs = env.reset(scene)
    targets = list(obs.rooms) + [(n, i) for i, n in sorted(obs.known().items())[:6]]
    for name, i in targets:
        a = Action("WALK", ((name, i),))
        result, state = env.simulate(a)
        out.append((result, state_of(state)))
        env.step(a)
    return out


def test_walks_delete_the_base_graph_s_edges_into_the_character_as_the_simulator_does(scenes_dir):
    fast, slow = fast_and_slow(walks_from_the_raw_graph, scenes_dir / "TrimmedTestScene1_graph.json")
    assert sum(r.executed for r, _ in slow) >= 4
    assert any(removed for _, (removed, *_) in slow)
    assert fast == slow
