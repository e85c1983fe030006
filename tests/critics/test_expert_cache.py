"""The memoised expert: a hit is the plan the expert would make, and states that differ never share a key."""

import random

import pytest

from pipeline.env.parser import parse_action
from pipeline.tasks.expert import ExpertError, expert_plan_from
from pipeline.critics.expert_cache import ExpertPlanCache, state_key
from pipeline.agents.walks import walk_targets
from tests.fixtures import kitchen_episode


def _walks(env):
    return walk_targets(env.observe())


def test_the_same_state_by_another_path_shares_a_key_and_a_hit_is_the_plan():
    ep = kitchen_episode(2)
    env, _ = ep.make_env()
    cache = ExpertPlanCache()
    start = env.state
    first = cache.plan_from(ep, env)
    assert first == expert_plan_from(ep, env) and cache.misses == 1
    a, b = _walks(env)[:2]
    assert env.step(a).executed and env.step(b).executed
    via_a = env.state
    env.restore(start)
    assert env.step(b).executed
    assert state_key(env.state) == state_key(via_a)  # walking to a first leaves nothing behind
    assert cache.plan_from(ep, env) == expert_plan_from(ep, env)
    env.restore(start)
    assert cache.plan_from(ep, env) == first and cache.hits == 1


def test_keys_tell_apart_position_hands_and_object_states():
    ep = kitchen_episode(1)
    env, _ = ep.make_env()
    keys = [state_key(env.state)]
    for line in ep.expert_plan:  # walks, an open, a grab, a put, a close: each changes the state
        assert env.step(line).executed
        keys.append(state_key(env.state))
    assert len(set(keys)) == len(keys)


def test_on_random_walks_and_actions_every_answer_is_the_experts():
    rng = random.Random(0)
    ep = kitchen_episode(2)
    env, _ = ep.make_env()
    cache = ExpertPlanCache()
    states = [env.state]
    for _ in range(40):
        env.restore(rng.choice(states))  # revisits: most lookups after the first few are hits
        options = _walks(env) + [parse_action(line) for line in ep.expert_plan]
        env.step(rng.choice(options))
        states.append(env.state)
        try:
            want = expert_plan_from(ep, env)
        except ExpertError as e:
            with pytest.raises(type(e)):
                cache.plan_from(ep, env)
            continue
        assert cache.plan_from(ep, env) == want
    assert cache.hits > 0 and cache.misses > 0


def test_another_episode_never_hits():
    one, other = kitchen_episode(1, episode_id="a"), kitchen_episode(1, episode_id="b", into="table")
    env, _ = one.make_env()
    cache = ExpertPlanCache()
    cache.plan_from(one, env)
    assert cache.plan_from(other, env) == expert_plan_from(other, env) and cache.hits == 0
