"""ProgPrompt's grounding of class-named lines (utils_execute.py:181-218), with the goal's ids ours."""

from types import SimpleNamespace

import numpy as np
import pytest

from pipeline.agents.program_executor import ProgramExecutor, executable_lines
from pipeline.env.actions import Action
from pipeline.env.goals import Goal, Predicate
from pipeline.planners.program_writer import ProgramLine, parse_line


def _state(**classes):
    nodes = [SimpleNamespace(id=i, class_name=c) for c, ids in classes.items() for i in ids]
    return SimpleNamespace(get_nodes=lambda: nodes)


GOAL = Goal([Predicate("ON", "table", 50, "cup", 1)])
STATE = _state(cup=[1, 2, 3], table=[50, 51], kitchen=[9], sink=[70])


def _executor(seed=0):
    return ProgramExecutor(STATE, GOAL, np.random.default_rng(seed))


def test_a_walk_goes_to_an_object_of_its_class_and_the_next_line_uses_it():
    ex = _executor()
    walk = ex.ground(ProgramLine("WALK", ("cup",)), set())
    assert walk.verb == "WALK" and walk.args[0][1] in (1, 2, 3)
    assert ex.ground(ProgramLine("GRAB", ("cup",)), set()) == Action("GRAB", (("cup", walk.args[0][1]),))


def test_walks_choose_at_random_among_the_class():
    targets = {_executor(seed).ground(ProgramLine("WALK", ("cup",)), set()).args[0][1] for seed in range(20)}
    assert targets == {1, 2, 3}


def test_a_class_the_goal_names_grounds_to_the_goals_object():
    ex = _executor()
    assert all(ex.ground(ProgramLine("WALK", ("table",)), set()).args[0][1] == 50 for _ in range(10))
    put = ex.ground(ProgramLine("PUTBACK", ("cup", "table")), {3})
    assert put == Action("PUTBACK", (("cup", 3), ("table", 50)))


def test_a_one_object_line_takes_the_only_object_of_its_class():
    assert _executor().ground(ProgramLine("WALK", ("sink",)), set()).args == (("sink", 70),)
    ex = _executor()
    ex.ground(ProgramLine("WALK", ("cup",)), set())
    assert ex.ground(ProgramLine("SWITCHON", ("sink",)), set()).args == (("sink", 70),)


def test_a_put_takes_a_held_object_and_is_skipped_without_one():
    ex = _executor()
    assert ex.ground(ProgramLine("PUTBACK", ("cup", "table")), {2}).args[0] == ("cup", 2)
    assert ex.ground(ProgramLine("PUTBACK", ("cup", "table")), {70}) == "no cup in hand"


def test_a_class_the_apartment_lacks_is_skipped():
    assert _executor().ground(ProgramLine("WALK", ("unicorn",)), set()) == "no unicorn in the apartment"
    assert _executor().ground(ProgramLine("PUTIN", ("cup", "unicorn")), {1}) == "no unicorn in the apartment"


@pytest.mark.parametrize(
    "text",
    ["fly cup", "grab", "grab cup table", "putin cup", "walk Cup(1)", "walk __import__('os')", "", "walk cup; rm"],
)
def test_a_line_that_is_not_verb_and_classes_is_refused_by_name(text):
    from pipeline.planners.program_writer import ProgramLineError

    with pytest.raises(ProgramLineError):
        parse_line(text)


def test_executable_lines_counts_what_ran_and_what_was_skipped(apartment1):
    from agent_fakes import make_episode

    episode = make_episode(apartment1)
    program = ["walk plate", "grab plate", "walk unicorn", "walk microwave", "open microwave", "putin plate microwave"]
    assert executable_lines(episode, program) == (5, 6, True)
    assert executable_lines(episode, ["walk microwave", "putin plate microwave"]) == (1, 2, False)
