"""The planner's stop signal: the one word for it, and the one rule that recognises it in any planner text."""

from __future__ import annotations

import re

DONE = "done"  # the stop as the pipeline writes it: the local planner's target at the goal, a stop Candidate's text

# done, done(), stop, end, eos, finish(ed), task (is) complete(d); brackets and trailing punctuation around them
_STOP = re.compile(r"^(?:done|stop|end|eos|finish(?:ed)?|task (?:is )?complete(?:d)?)\s*(?:\(\s*\))?$")


def is_stop_text(text: object) -> bool:
    """Whether `text` says the task is complete: case, quotes, a code fence, brackets (`[end]`, `<end>`) and
    trailing punctuation ignored."""
    if not isinstance(text, str):
        return False
    t = re.sub(r"```[a-z]*", "", text).strip().strip("`'\"*").strip().lower().rstrip(".!;").strip()
    return bool(_STOP.match(t) or _STOP.match(t.strip("[]<> ")))
