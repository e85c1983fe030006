"""The one stop recogniser (pipeline.stop) serves the agents' candidates and the LLM replies alike."""

import pytest

from pipeline.agents.base import is_stop
from pipeline.env.parser import parse_action
from pipeline.planners.base import Candidate
from pipeline.planners.prompts import Reply, candidates_from_replies
from pipeline.stop import DONE, is_stop_text


@pytest.mark.parametrize(
    "text",
    ["done", "Done.", "done()", "`done()`", "```python\ndone()\n```", "[END]", "<end>", "eos", "Task is complete!"],
)
def test_stop_texts(text):
    assert is_stop_text(text)


@pytest.mark.parametrize(
    "text", ["not done", "done with the cup", "walk to the end", "", "stopwatch", "completed task list", None, 3]
)
def test_not_stop_texts(text):
    assert not is_stop_text(text)


def test_a_stop_candidate_has_no_action():
    assert is_stop(Candidate(DONE, None))
    assert not is_stop(Candidate(DONE, parse_action("[WALK] <kitchen> (11)")))  # an action is never the stop


def test_a_stop_reply_becomes_the_stop_candidate():
    (c,) = candidates_from_replies([Reply("Done.", -0.5)], {11: "kitchen"})
    assert (c.text, c.action) == (DONE, None) and is_stop(c)
