"""The planner interface. Agents and planners meet only here."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from pipeline.env.actions import Action
from pipeline.env.goals import Goal
from pipeline.env.observation import Observation


@dataclass
class PlannerContext:
    goal: Goal
    goal_text: str
    observation: Observation
    history: list[str] = field(default_factory=list)  # executed actions so far, short form (pipeline.text.short_action)
    feedback: list[str] = field(default_factory=list)  # why the last proposals at this step were rejected
    goal_classes: set[str] = field(default_factory=set)
    # False: the planner is not offered the stop. Closed-loop agents ask so (an episode ends only when the goal
    # holds or at the step limit); an open-loop program or sampled plan still ends at its stop.
    allow_stop: bool = True


@dataclass
class Candidate:
    text: str  # what the planner said (one action)
    action: Action | None  # parsed and grounded, None when it did not parse
    logprob: float = 0.0  # log pi_llm(a|s); 0.0 when the backend gives no probabilities
    error: str | None = None  # parse error, timeout, backend failure


@dataclass
class PlannerUsage:
    calls: int = 0
    tokens_in: int = 0
    tokens_out: int = 0
    seconds: float = 0.0

    def add(self, tokens_in: int, tokens_out: int, seconds: float) -> None:
        self.calls += 1
        self.tokens_in += tokens_in
        self.tokens_out += tokens_out
        self.seconds += seconds


class PlannerError(RuntimeError):
    """A backend that cannot be used at all (unreachable endpoint, unknown model, missing key)."""


class Planner(Protocol):
    name: str
    usage: PlannerUsage

    def propose(self, ctx: PlannerContext, n: int = 1) -> list[Candidate]:
        """Up to n candidate next actions, most probable first. Never raises for a bad reply:
        a reply that does not parse is a Candidate with action=None and the error set."""
        ...

    def propose_plan(self, ctx: PlannerContext, max_steps: int) -> list[Candidate]:
        """A whole program for the remaining task (open-loop methods such as ProgPrompt)."""
        ...
