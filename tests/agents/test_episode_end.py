"""One episode end for every method (base.EPISODE_END), one candidate budget for the guided ones, the critics'
boundaries, and that each ablation removes exactly its component. Scripted planners; critics that would veto a
stop if they were ever asked."""

import numpy as np
import pytest
from tests.agents.agent_fakes import (
    EXPERT,
    N_CANDIDATES,
    ScriptedPlanner,
    TableQuality,
    TruthFeasibility,
    ev_params,
    make_episode,
    short,
)

from pipeline.agents.base import NOT_DONE
from pipeline.agents.registry import METHODS, make_agent
from pipeline.agents.rollout import rollout
from pipeline.env import VirtualHomeEnv
from pipeline.text import candidate_text

PUTIN = "[PUTIN] <plate> (2001) <microwave> (297)"  # infeasible before the microwave is opened
AT_OPEN = tuple(short(a) for a in EXPERT[:3])
AFTER_TWO = tuple(short(a) for a in EXPERT[:2])
OPEN_LOOP = ("progprompt", "tree_planner")
CLOSED_LOOP = tuple(m for m in METHODS if m not in OPEN_LOOP)


@pytest.fixture
def episode(apartment1):
    return make_episode(apartment1)


class StopHatingFeasibility(TruthFeasibility):
    """The truth for actions; P(feasible) 0 for the stop signal: a critic that judged stops would veto them."""

    def p_feasible(self, texts):
        out = super().p_feasible(texts)
        return np.where([candidate_text(t) == "done" for t in texts], 0.0, out)


class Recording:
    """Wraps a critic and keeps the action text of every input it was given."""

    def __init__(self, critic):
        self.critic, self.actions = critic, []

    def score(self, texts):
        self.actions += [candidate_text(t) for t in texts]
        return self.critic.score(texts)

    def p_feasible(self, texts):
        self.actions += [candidate_text(t) for t in texts]
        return self.critic.p_feasible(texts)


def _critics(env, quality=None):
    return {
        "feasibility": Recording(StopHatingFeasibility(env)),
        "quality": Recording(quality or TableQuality({"done": 0.0}, default=9.0)),
        "dgap": Recording(quality or TableQuality({"done": 0.0}, default=9.0)),
    }


def _make(method, planner, critics, **kw):
    return make_agent(
        method,
        planner,
        critics,
        ev_params(**kw.pop("params", {})),
        **{"tau": 5.0, "beta": 1.0, "n_candidates": N_CANDIDATES, **kw},
    )


def _premature_stop_planner():
    """After two actions the planner ranks "done" first, the expert's next action second; told that the task is
    not done, it answers with the expert's next action."""

    def not_done(ctx):
        if NOT_DONE in ctx.feedback:
            k = len(ctx.history)
            return [(EXPERT[k], 0.0)] if k < len(EXPERT) else None
        return None

    return ScriptedPlanner(table={AFTER_TWO: [("done", -0.1), (EXPERT[2], -1.0)]}, on_feedback=not_done)


@pytest.mark.parametrize("method", CLOSED_LOOP)
def test_a_top_ranked_stop_never_ends_the_episode_and_the_goal_does(episode, method):
    """The planner's top proposal after two actions is "done" although the goal does not hold: no closed-loop
    method stops there, no critic sees the stop, and the episode ends when the goal holds."""
    env = VirtualHomeEnv()
    critics = _critics(env)
    rec = rollout(episode, _make(method, _premature_stop_planner(), critics, n_candidates=2), 20, 0, env=env)
    assert rec.success and rec.stop_reason == "goal" and rec.n_sent == len(EXPERT) and rec.agent_errors == 0
    assert rec.stops_dropped >= 1 and rec.step_records[2].stops_dropped >= 1
    assert all(p.verdict != "stop" and p.text != "done" for s in rec.step_records for p in s.proposals)
    assert all("done" not in c.actions for c in critics.values())


@pytest.mark.parametrize("method", CLOSED_LOOP)
def test_a_planner_that_only_stops_runs_the_episode_to_its_step_limit(episode, method):
    env = VirtualHomeEnv()
    critics = _critics(env)
    rec = rollout(episode, _make(method, ScriptedPlanner(plan=[]), critics), max_steps=3, seed=0, env=env)
    assert rec.stop_reason == "step_limit" and rec.steps == 3 and rec.n_sent == 0 and not rec.success
    assert rec.planner_errors == 3 and all("done" not in c.actions for c in critics.values())


@pytest.mark.parametrize("method", OPEN_LOOP)
def test_an_open_loop_method_ends_where_its_program_ends(episode, method):
    env = VirtualHomeEnv()
    rec = rollout(episode, _make(method, ScriptedPlanner(plan=EXPERT[:2]), _critics(env)), 20, 0, env=env)
    assert [s.action for s in rec.step_records if s.action] == EXPERT[:2]
    assert rec.stop_reason == "plan_end" and rec.steps == 2 and not rec.success


def test_the_stop_is_offered_only_to_an_open_loop_plan(episode):
    """The contexts the agents build: closed loop without the stop, ProgPrompt's program and Tree-Planner's
    sampled plans with it."""
    seen = {}
    for method in ("lid", "ddcg", "progprompt", "tree_planner"):

        class Spy(ScriptedPlanner):
            def propose(self, ctx, n=1):
                seen.setdefault(method, set()).add(ctx.allow_stop)
                return super().propose(ctx, n)

            def propose_plan(self, ctx, max_steps):
                seen.setdefault(method, set()).add(ctx.allow_stop)
                return super().propose_plan(ctx, max_steps)

        env = VirtualHomeEnv()
        extra = {"n_plans": 2} if method == "tree_planner" else {}
        rollout(episode, _make(method, Spy(), _critics(env), **extra), max_steps=3, seed=0, env=env)
    assert seen == {"lid": {False}, "ddcg": {False}, "progprompt": {True}, "tree_planner": {True}}


# -- the candidate budget --------------------------------------------------------------------------
class FreshPlanner(ScriptedPlanner):
    """Every call: n new walks to made-up objects, never proposed before, all of them refused by the simulator."""

    def __init__(self):
        super().__init__()
        self.k = 0

    def propose(self, ctx, n=1):
        super().propose(ctx, n)  # the call log
        out = [(f"[WALK] <thing> ({5000 + self.k + i})", -0.1 * i) for i in range(n)]
        self.k += n
        from agent_fakes import cand

        return [cand(t, lp) for t, lp in out]


class Nothing:
    def p_feasible(self, texts):
        return np.zeros(len(texts))

    def score(self, texts):
        return np.zeros(len(texts))


GUIDED = (
    "lid_checked",
    "inner_monologue",
    "dgap",
    "ddcg",
    "ddcg_no_cf",
    "ddcg_no_cq",
    "ddcg_no_sim",
    "ddcg_oracle",
)


@pytest.mark.parametrize("budget", (3, 5))
@pytest.mark.parametrize("method", GUIDED)
def test_no_method_considers_more_distinct_candidates_than_the_budget_in_a_step(episode, method, budget):
    """Every proposal is new and nothing passes: each guided method uses its whole budget in a step (Inner
    Monologue once something has failed) and never more; the records count what it considered."""
    critics = {k: Nothing() for k in ("feasibility", "quality", "dgap")}
    planner = FreshPlanner()
    agent = _make(method, planner, critics, n_candidates=2, params={"candidate_budget": budget})
    rec = rollout(episode, agent, max_steps=3, seed=0)
    assert rec.planner_errors == 0 and rec.agent_errors == 0  # nothing asked of the planner beyond the budget
    if method != "lid_checked":  # its beam may not hold its first proposal; then the beam's last is over budget
        assert not any(p.verdict == "over_budget" for s in rec.step_records for p in s.proposals)
    for s in rec.step_records:
        distinct = {p.action for p in s.proposals if p.verdict not in ("unused", "over_budget", "random_walk")}
        assert s.candidates_considered == len(distinct) <= budget
    if method == "inner_monologue":  # it sends the first candidate that has not failed: asked for the budget
        assert planner.calls[-1][4] == budget and rec.step_records[-1].candidates_considered == 1
    else:
        assert rec.step_records[-1].candidates_considered == budget
    assert rec.candidates_considered == sum(s.candidates_considered for s in rec.step_records)


# -- boundaries --------------------------------------------------------------------------------
class ConstantFeasibility:
    def __init__(self, p):
        self.p = p

    def p_feasible(self, texts):
        return np.full(len(texts), self.p)


def test_a_cq_score_exactly_tau_is_accepted(episode):
    env = VirtualHomeEnv()
    critics = {"feasibility": TruthFeasibility(env), "quality": TableQuality({short(EXPERT[0]): 6.0}, default=1.0)}
    agent = _make("ddcg", ScriptedPlanner(), critics, tau=6.0, params={"candidate_budget": 1})
    first = rollout(episode, agent, max_steps=1, seed=0, env=env).step_records[0]
    assert first.action == EXPERT[0] and first.proposals[0].verdict == "chosen" and first.fallback is None


def test_a_dgap_score_exactly_its_threshold_is_accepted(episode):
    dgap = TableQuality({short(EXPERT[0]): 4.0}, default=1.0)
    agent = _make("dgap", ScriptedPlanner(), {"dgap": dgap}, dgap_threshold=4.0, params={"candidate_budget": 1})
    first = rollout(episode, agent, max_steps=1, seed=0).step_records[0]
    assert first.action == EXPERT[0] and first.proposals[0].verdict == "chosen" and first.fallback is None


def test_p_feasible_exactly_at_cf_threshold_passes(episode):
    critics = {"feasibility": ConstantFeasibility(0.6), "quality": TableQuality(default=9.0)}
    params = {"feasibility_threshold": 0.6, "candidate_budget": 1}
    for method in ("ddcg", "ddcg_no_cq"):
        first = rollout(episode, _make(method, ScriptedPlanner(), critics, params=params), 1, 0).step_records[0]
        assert first.action == EXPERT[0] and first.proposals[0].verdict == "chosen"
        assert first.proposals[0].p_feasible == 0.6


# -- ablations remove exactly their component --------------------------------------------------
def _putin_first():
    return ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1), (EXPERT[3], -1.0)]})


def test_no_sim_re_sends_a_failed_action_and_never_reads_the_simulators_failure(episode):
    """A C_F that wrongly passes the premature putin: DDCG sends it once, reads "failed: ..." and opens the
    microwave; ddcg_no_sim sends it again and again and no planner call carries a "failed:" line. It still
    uses both critics."""
    critics = {"feasibility": ConstantFeasibility(1.0), "quality": TableQuality(default=9.0)}
    planner = _putin_first()
    rec = rollout(episode, _make("ddcg_no_sim", planner, critics, n_candidates=2), max_steps=8, seed=0)
    assert [s.action for s in rec.step_records].count(PUTIN) >= 2 and not rec.success
    assert rec.failures_by_error_type.get("afford", 0) >= 2
    assert not any(f.startswith("failed:") for call in planner.calls for f in call[3])
    assert not any(f.startswith("failed:") for s in rec.step_records for f in s.feedback)
    sent = [p for s in rec.step_records for p in s.proposals if p.verdict == "chosen"]
    assert all(p.p_feasible == 1.0 and p.quality == 9.0 for p in sent)

    planner = _putin_first()
    rec = rollout(episode, _make("ddcg", planner, critics, n_candidates=2), max_steps=20, seed=0)
    assert [s.action for s in rec.step_records].count(PUTIN) == 2 and rec.success  # once too early, once right
    assert any(f.startswith("failed: putin plate(2001) microwave(297)") for call in planner.calls for f in call[3])


def test_cq_never_scores_a_candidate_that_cf_rejected(episode):
    env = VirtualHomeEnv()
    cq = Recording(TableQuality(default=9.0))
    critics = {"feasibility": TruthFeasibility(env), "quality": cq}
    agent = _make("ddcg", _putin_first(), critics, n_candidates=2)
    rec = rollout(episode, agent, max_steps=20, seed=0, env=env)
    at_open = rec.step_records[3]
    assert [p.verdict for p in at_open.proposals] == ["infeasible", "chosen"]
    rejected = [p for s in rec.step_records for p in s.proposals if p.verdict == "infeasible"]
    passed = [p for s in rec.step_records for p in s.proposals if p.p_feasible is not None and p.p_feasible >= 0.5]
    assert rejected and all(p.quality is None for p in rejected)
    assert len(cq.actions) == len(passed) and cq.actions.count(short(PUTIN)) == 1  # only after the open
    assert rec.success
