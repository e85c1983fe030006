"""One stop rule for every method (base.STOP_RULE), the critics' boundaries, and that each ablation removes
exactly its component. Scripted planners; critics that would veto a stop if they were ever asked."""

import numpy as np
import pytest
from agent_fakes import EXPERT, ScriptedPlanner, TableQuality, TruthFeasibility, ev_params, make_episode, short

from pipeline.agents.registry import METHODS, make_agent
from pipeline.agents.rollout import rollout
from pipeline.agents.registry import needs_llm_backend
from pipeline.env import VirtualHomeEnv
from pipeline.text import candidate_text

PUTIN = "[PUTIN] <plate> (2001) <microwave> (297)"  # infeasible before the microwave is opened
AT_OPEN = tuple(short(a) for a in EXPERT[:3])
DETOUR = "[WALK] <bathroom> (1)"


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
        "quality_progress": Recording(quality or TableQuality({"done": 0.0}, default=9.0)),
    }


def _make(method, planner, critics, **kw):
    return make_agent(method, planner, critics, ev_params(**kw.pop("params", {})), **{"tau": 5.0, "beta": 1.0, **kw})


@pytest.mark.parametrize("method", METHODS)
def test_every_method_ends_the_episode_at_the_planners_stop_and_no_critic_sees_it(episode, method):
    """The plan is two actions, then "done": every method sends exactly those two and stops, although the
    goal does not hold and both critics would reject "done". ProgPrompt's program and Tree-Planner's tree end
    at the same stop ('plan_end')."""
    env = VirtualHomeEnv()
    critics = _critics(env)
    agent = _make(method, ScriptedPlanner(plan=EXPERT[:2]), critics)
    rec = rollout(episode, agent, max_steps=20, seed=0, env=env)
    assert [s.action for s in rec.step_records if s.action] == EXPERT[:2]
    assert rec.steps == rec.n_sent == 2 and not rec.success and rec.agent_errors == 0
    assert rec.stop_reason == ("plan_end" if method in ("progprompt", "tree_planner") else "planner_stop")
    assert all("done" not in c.actions for c in critics.values())


GUIDED = ("ddcg", "ddcg_no_cf", "ddcg_no_cq", "ddcg_no_sim", "dgap")


@pytest.mark.parametrize("method", GUIDED + ("inner_monologue",))
def test_a_stop_that_is_not_top_ranked_is_dropped(episode, method):
    """ "done" second at every state: never taken, never judged; the expert plan runs to the goal."""
    env = VirtualHomeEnv()
    critics = _critics(env)
    history = [tuple(short(a) for a in EXPERT[:k]) for k in range(len(EXPERT))]
    table = {h: [(EXPERT[k], 0.0), ("done", -0.1)] for k, h in enumerate(history)}
    agent = _make(method, ScriptedPlanner(table=table), critics, n_candidates=2)
    rec = rollout(episode, agent, max_steps=20, seed=0, env=env)
    assert rec.success and rec.stop_reason == "goal" and rec.n_sent == len(EXPERT)
    if method != "inner_monologue":  # it asks for one candidate until something fails
        assert [p.verdict for p in rec.step_records[0].proposals] == ["chosen", "unused"]
    assert all("done" not in c.actions for c in critics.values())


FIRST_REJECTION = {"ddcg_no_cf": "low_quality", "dgap": "low_score"}  # the others: C_F rejects it


@pytest.mark.parametrize("method", GUIDED)
def test_a_top_ranked_stop_ends_the_episode_in_a_later_round_too(episode, method):
    """Round 1: the premature putin, which the critics reject; round 2 (with feedback): "done" on top."""
    env = VirtualHomeEnv()
    critics = _critics(env, quality=TableQuality({short(PUTIN): 1.0, "done": 0.0}, default=9.0))
    planner = ScriptedPlanner(table={(): [(PUTIN, 0.0)]}, on_feedback=lambda ctx: [("done", -0.1), (EXPERT[0], -0.5)])
    rec = rollout(episode, _make(method, planner, critics, n_candidates=2), max_steps=20, seed=0, env=env)
    assert rec.stop_reason == "planner_stop" and rec.n_sent == 0 and rec.steps == 0
    first = FIRST_REJECTION.get(method, "infeasible")
    assert [p.verdict for p in rec.step_records[0].proposals] == [first, "stop", "unused"]


def test_without_cq_the_stop_is_honoured_exactly_as_with_it(episode):
    """w/o C_Q loses C_Q and nothing else: with the same planner both stop at the same turn."""
    ends = {}
    for method in ("ddcg", "ddcg_no_cq", "ddcg_no_cf"):
        env = VirtualHomeEnv()
        table = {(): [(EXPERT[0], 0.0)], (short(EXPERT[0]),): [("done", 0.0), (EXPERT[1], -0.1)]}
        rec = rollout(
            episode, _make(method, ScriptedPlanner(table=table), _critics(env), n_candidates=2), 20, 0, env=env
        )
        ends[method] = (rec.stop_reason, rec.steps, rec.n_sent)
    assert set(ends.values()) == {("planner_stop", 1, 1)}


# -- critics_judge_stop -----------------------------------------------------------------------------
JUDGE = {"critics_judge_stop": True}
AFTER_TWO = tuple(short(a) for a in EXPERT[:2])


def _premature_stop_planner():
    """After two actions the planner ranks "done" first, the expert's next action second."""
    return ScriptedPlanner(table={AFTER_TWO: [("done", -0.1), (EXPERT[2], -1.0)]})


@pytest.mark.parametrize("method", ("ddcg", "ddcg_no_cf", "dgap"))
def test_judging_the_stop_lets_a_low_score_veto_a_premature_stop(episode, method):
    env = VirtualHomeEnv()
    quality = TableQuality({"done": 0.0}, default=9.0)
    critics = {"feasibility": TruthFeasibility(env), "quality": Recording(quality), "dgap": Recording(quality)}
    agent = _make(method, _premature_stop_planner(), critics, n_candidates=2, params=JUDGE)
    rec = rollout(episode, agent, max_steps=20, seed=0, env=env)
    assert rec.success and rec.stop_reason == "goal" and rec.n_sent == len(EXPERT)
    assert [p.verdict for p in rec.step_records[2].proposals] == [FIRST_REJECTION.get(method, "low_quality"), "chosen"]
    judged = critics["dgap" if method == "dgap" else "quality"].actions
    assert "done" in judged
    plain = rollout(episode, _make(method, _premature_stop_planner(), critics, n_candidates=2), 20, 0, env=env)
    assert plain.stop_reason == "planner_stop" and plain.n_sent == 2  # the default: the stop is final


def test_a_stop_the_critics_pass_ends_the_episode(episode):
    env = VirtualHomeEnv()
    critics = {"feasibility": TruthFeasibility(env), "quality": TableQuality({"done": 9.5}, default=9.0)}
    rec = rollout(
        episode, _make("ddcg", _premature_stop_planner(), critics, n_candidates=2, params=JUDGE), 20, 0, env=env
    )
    assert rec.stop_reason == "planner_stop" and rec.n_sent == 2
    assert [p.verdict for p in rec.step_records[2].proposals] == ["stop", "not_chosen"]


def test_without_cq_a_judged_stop_still_ends_the_episode(episode):
    """C_F passes any stop (stopping breaks no rule), so w/o C_Q the judged stop ends the episode as before."""
    env = VirtualHomeEnv()
    critics = {"feasibility": TruthFeasibility(env)}
    agent = _make("ddcg_no_cq", _premature_stop_planner(), critics, n_candidates=2, params=JUDGE)
    rec = rollout(episode, agent, 20, 0, env=env)
    assert rec.stop_reason == "planner_stop" and rec.n_sent == 2


def test_a_rejected_stop_is_never_the_fallback(episode):
    """Everything scores below tau and "done" scores highest: the fallback sends the best action, not the stop."""
    env = VirtualHomeEnv()
    critics = {"feasibility": TruthFeasibility(env), "quality": TableQuality({"done": 4.0}, default=1.0)}
    params = {**JUDGE, "max_retries": 0}
    rec = rollout(
        episode, _make("ddcg", _premature_stop_planner(), critics, n_candidates=2, params=params), 3, 0, env=env
    )
    third = rec.step_records[2]
    assert third.fallback == "best_rejected" and third.action == EXPERT[2]


# -- boundaries --------------------------------------------------------------------------------
class ConstantFeasibility:
    def __init__(self, p):
        self.p = p

    def p_feasible(self, texts):
        return np.full(len(texts), self.p)


def test_a_cq_score_exactly_tau_is_accepted(episode):
    env = VirtualHomeEnv()
    critics = {"feasibility": TruthFeasibility(env), "quality": TableQuality({short(EXPERT[0]): 6.0}, default=1.0)}
    agent = _make("ddcg", ScriptedPlanner(), critics, tau=6.0, params={"max_retries": 0, "fallback": "stop"})
    first = rollout(episode, agent, max_steps=1, seed=0, env=env).step_records[0]
    assert first.action == EXPERT[0] and first.proposals[0].verdict == "chosen" and first.fallback is None


def test_a_dgap_score_exactly_its_threshold_is_accepted(episode):
    dgap = TableQuality({short(EXPERT[0]): 4.0}, default=1.0)
    agent = _make("dgap", ScriptedPlanner(), {"dgap": dgap}, dgap_threshold=4.0, params={"max_retries": 0})
    first = rollout(episode, agent, max_steps=1, seed=0).step_records[0]
    assert first.action == EXPERT[0] and first.proposals[0].verdict == "chosen" and first.fallback is None


def test_p_feasible_exactly_at_cf_threshold_passes(episode):
    critics = {"feasibility": ConstantFeasibility(0.6), "quality": TableQuality(default=9.0)}
    params = {"feasibility_threshold": 0.6, "max_retries": 0, "fallback": "stop"}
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


# -- methods the local policy cannot play --------------------------------------------------------
def test_open_loop_methods_need_an_llm_backend_only_under_local():
    for m in METHODS:
        why = needs_llm_backend(m, "local")
        assert (why is not None) == (m in ("progprompt", "tree_planner"))
        assert why is None or why.startswith("needs an LLM backend")
        assert needs_llm_backend(m, "openai") is None and needs_llm_backend(m, "hf") is None
