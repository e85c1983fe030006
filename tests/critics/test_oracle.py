"""Progress labels and the oracle critics, on hand-built states of tests.fixtures.kitchen_episode."""

import math

import numpy as np
import pytest

from pipeline.critics.oracle import (
    OracleCritics,
    expert_action_or_none,
    progress_from_extra_steps,
    progress_label,
    steps_to_goal,
)
from pipeline.env.parser import parse_action
from pipeline.stop import DONE
from pipeline.text import render_critic_input, short_action
from tests.fixtures import kitchen_episode

GRABBED = 3  # kitchen_episode(into="table"): walk dining_room, walk plate, grab plate


@pytest.fixture
def holding_plate():
    """The plate in hand beside the kitchen counter; the expert walks to the table next."""
    ep = kitchen_episode(1, into="table")
    env, _ = ep.make_env()
    for line in ep.expert_plan[:GRABBED]:
        assert env.step(line).executed
    return ep, env


def test_the_band_from_extra_steps():
    assert [progress_from_extra_steps(d) for d in (-1, 0, 1, 2, 5)] == [9.0, 9.0, 6.0, 3.0, 3.0]
    assert progress_from_extra_steps(math.inf) == progress_from_extra_steps(math.nan) == 3.0


def test_expert_action_gets_10_a_detour_less_an_undo_the_floor(holding_plate):
    ep, env = holding_plate
    start = env.state
    expert = expert_action_or_none(ep, env)
    assert short_action(expert) == "walk table(226)"

    def label(line):
        return progress_label(ep, env, parse_action(line), expert)

    assert label("[WALK] <table> (226)") == 10.0
    detour = label("[WALK] <microwave> (297)")  # one wasted step: from there, still walk to the table
    assert 3.0 < detour < 10.0 and detour == 6.0
    assert label("[PUTBACK] <plate> (901) <kitchen_counter> (230)") == 3.0  # puts back what the expert just grabbed
    assert label("[WALK] <bathroom> (1)") == 3.0  # walks away to another room
    assert progress_label(ep, env, None, expert) == 3.0  # stopping before the goal holds
    assert env.state is start  # every simulation was undone


def test_steps_to_goal(holding_plate):
    ep, env = holding_plate
    assert steps_to_goal(ep, env, parse_action("[WALK] <table> (226)")) == 2.0  # walk, then putback
    assert steps_to_goal(ep, env, parse_action("[OPEN] <kitchen_counter> (230)")) == math.inf  # refused
    assert steps_to_goal(ep, env, None) == math.inf
    env.step("[WALK] <table> (226)")
    env.step("[PUTBACK] <plate> (901) <table> (226)")
    assert ep.goal.holds(env.state) and steps_to_goal(ep, env, None) == 0.0
    assert progress_label(ep, env, None, None) == 10.0  # at the goal the expert stops
    assert progress_label(ep, env, parse_action("[WALK] <microwave> (297)"), None) == 6.0  # a wasted step


def _texts(ep, env, lines):
    obs = env.observe()
    out = []
    for line in lines:
        a = None if line == DONE else parse_action(line)
        out.append(
            render_critic_input(ep.goal_text, obs, [], DONE if a is None else short_action(a), ep.goal_classes(), a)
        )
    return out


def test_oracle_critics_read_the_state_they_are_shown(holding_plate):
    ep, env = holding_plate
    oracle = OracleCritics()
    oracle.reset(ep)
    with pytest.raises(RuntimeError, match="see"):
        oracle.score(["x"])
    oracle.see(env.state)
    lines = [
        "[WALK] <table> (226)",
        "[WALK] <microwave> (297)",
        "[PUTBACK] <plate> (901) <kitchen_counter> (230)",
        "[PUTBACK] <plate> (901) <table> (226)",  # not close to the table yet
    ]
    texts = _texts(ep, env, lines) + ["goal: x || action: fly to the moon"]
    assert oracle.p_feasible(texts).tolist() == [1.0, 1.0, 1.0, 0.0, 0.0]
    assert oracle.score(texts).tolist() == [10.0, 6.0, 3.0, 0.0, 0.0]
    env.step("[WALK] <table> (226)")
    oracle.see(env.state)  # a new state: the verdicts follow it
    assert oracle.p_feasible(_texts(ep, env, lines[3:])).tolist() == [1.0]
    assert np.array_equal(oracle.score(_texts(ep, env, lines[3:])), [10.0])
