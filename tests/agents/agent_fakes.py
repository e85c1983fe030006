"""Scripted planners, truth-telling critics and a hand-built episode for the agent tests (no model)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pipeline.env import Goal, Predicate, parse_action, resources
from pipeline.env.environment import GraphPatch
from pipeline.planners.base import Candidate, PlannerUsage
from pipeline.tasks.episode import Episode
from pipeline.text import candidate_text, short_action
from tests.params_helpers import section

PLATE, COUNTER, MICROWAVE, KITCHEN = 2001, 230, 297, 201
EXPERT = [
    "[WALK] <plate> (2001)",
    "[GRAB] <plate> (2001)",
    "[WALK] <microwave> (297)",
    "[OPEN] <microwave> (297)",
    "[PUTIN] <plate> (2001) <microwave> (297)",
]
PLATE_IN_MICROWAVE = Predicate("INSIDE", "microwave", MICROWAVE, "plate", 1)
MICROWAVE_ON = Predicate("SWITCHED_ON", "microwave", MICROWAVE)


def ev_params(**overrides):
    """params.yaml's evaluation section with `overrides` (the schema has no defaults)."""
    return section("evaluation", **overrides)


# params.yaml's planner.num_candidates: make_agent's n_candidates when a test passes the evaluation section alone
# (the agents have no default of their own)
N_CANDIDATES = section("planner").num_candidates


def guided_kw(**overrides):
    """What make_agent passes a GuidedAgent (DDCG, DGAP) from params.yaml, for a test that builds one itself."""
    ev = ev_params()
    kw = dict(
        n_candidates=N_CANDIDATES,
        budget=ev.candidate_budget,
        selection=ev.selection,
        sim_feedback=ev.sim_feedback,
    )
    return {**kw, **overrides}


def ddcg_kw(**overrides):
    """guided_kw and C_F's threshold, as make_agent passes a DDCGAgent."""
    return guided_kw(feasibility_threshold=ev_params().feasibility_threshold, **overrides)


def short(line: str) -> str:
    return short_action(parse_action(line))


def make_episode(apartment: Path, predicates=(PLATE_IN_MICROWAVE,), expert=EXPERT, episode_id="ep-plate") -> Episode:
    """Apartment 1 with a plate on the kitchen counter (the character starts in the bathroom)."""
    patch = GraphPatch(
        add_nodes=[
            {
                "id": PLATE,
                "class_name": "plate",
                "category": "Props",
                "properties": resources.properties_data()["plate"],
                "states": [],
            }
        ],
        add_edges=[
            {"from_id": PLATE, "to_id": COUNTER, "relation_type": "ON"},
            {"from_id": PLATE, "to_id": KITCHEN, "relation_type": "INSIDE"},
        ],
    )
    return Episode(
        episode_id, "TrimmedTestScene1", str(apartment), patch, Goal(tuple(predicates)), list(expert), "test", 0
    )


def cand(text: str, logprob: float = 0.0) -> Candidate:
    try:
        action = parse_action(text)
    except Exception:
        action = None
    return Candidate(text, action, logprob, None if action is not None or text.lower() == "done" else "parse")


def next_index(history, plan_short) -> int:
    """Largest k with history ending in plan[:k] (0 when none)."""
    for k in range(min(len(history), len(plan_short)), 0, -1):
        if list(history[-k:]) == plan_short[:k]:
            return k
    return 0


class ScriptedPlanner:
    """Replays a plan. `table` maps an executed-history tuple (short forms) to the candidates to
    return there, as (text, logprob) pairs, most probable first; elsewhere the next plan line with
    logprob 0. `on_feedback(ctx) -> list | None` may override when ctx.feedback is non-empty."""

    name = "scripted"

    def __init__(self, plan=EXPERT, table=None, on_feedback=None, plans_by_goal=None, program=None):
        self.plan = [short(a) for a in plan]
        self.table = {tuple(k): v for k, v in (table or {}).items()}
        self.on_feedback = on_feedback
        self.plans_by_goal = {g: [short(a) for a in p] for g, p in (plans_by_goal or {}).items()}
        self.program = program
        self.usage = PlannerUsage()
        self.calls: list = []  # (kind, goal_text, history, feedback, n)

    def _plan_for(self, ctx):
        return self.plans_by_goal.get(ctx.goal_text, self.plan)

    def propose(self, ctx, n=1):
        self.calls.append(("propose", ctx.goal_text, tuple(ctx.history), tuple(ctx.feedback), n))
        self.usage.add(10, 3, 0.0)
        if ctx.feedback and self.on_feedback is not None:
            out = self.on_feedback(ctx)
            if out is not None:
                return [cand(t, lp) for t, lp in out][:n]
        h = tuple(ctx.history)
        if h in self.table:
            return [cand(t, lp) for t, lp in self.table[h]][:n]
        plan = self._plan_for(ctx)
        k = next_index(ctx.history, plan)
        return [cand(plan[k] if k < len(plan) else "done")]

    def propose_plan(self, ctx, max_steps):
        self.calls.append(("plan", ctx.goal_text, tuple(ctx.history), tuple(ctx.feedback), max_steps))
        self.usage.add(20, 30, 0.0)
        lines = self.program if self.program is not None else self.plan[next_index(ctx.history, self.plan) :]
        return [cand(t) for t in lines][:max_steps] + [cand("done")]


class TruthFeasibility:
    """C_F that knows the truth: simulates the candidate in the live environment."""

    def __init__(self, env):
        self.env, self.calls, self.texts = env, 0, []

    def p_feasible(self, texts):
        self.calls += 1
        out = []
        for t in texts:
            self.texts.append(t)
            action_text = candidate_text(t)
            if action_text == "done":  # stopping breaks no rule
                out.append(1.0)
                continue
            try:
                out.append(1.0 if self.env.simulate(parse_action(action_text))[0].executed else 0.0)
            except Exception:
                out.append(0.0)
        return np.array(out)


class TableQuality:
    """C_Q (or DGAP's regressor) with a score per action text (short form), `default` elsewhere."""

    def __init__(self, scores=None, default=8.0):
        self.scores, self.default, self.calls = dict(scores or {}), default, 0

    def score(self, texts):
        self.calls += 1
        return np.array([self.scores.get(candidate_text(t), self.default) for t in texts], dtype=float)


class FlakyPlanner(ScriptedPlanner):
    """A ScriptedPlanner that misbehaves on chosen calls: 'raise', 'hang', 'garbage' (not a list),
    'text' (unparsable text), 'empty'."""

    def __init__(self, faults: dict[int, str], hang_s: float = 2.0, **kw):
        super().__init__(**kw)
        self.faults, self.hang_s, self.n_calls = faults, hang_s, 0

    def propose(self, ctx, n=1):
        i, self.n_calls = self.n_calls, self.n_calls + 1
        fault = self.faults.get(i) or self.faults.get("all")
        if fault == "raise":
            raise RuntimeError("backend exploded")
        if fault == "hang":
            time.sleep(self.hang_s)
        if fault == "garbage":
            return 42
        if fault == "text":
            return [Candidate("pick up the thing, please!!", None, -0.1, "parse")]
        if fault == "empty":
            return []
        return super().propose(ctx, n)
