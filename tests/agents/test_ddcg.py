"""DDCG (Algorithm 1, Eq. 3) and its ablations, with scripted planners and truth-telling critics."""

import math

import numpy as np
import pytest
from tests.agents.agent_fakes import (
    EXPERT,
    N_CANDIDATES,
    ScriptedPlanner,
    TableQuality,
    TruthFeasibility,
    ddcg_kw,
    make_episode,
    short,
    ev_params,
)

from pipeline.agents.registry import make_agent
from pipeline.agents.rollout import rollout
from pipeline.agents.ddcg import DDCGAgent
from pipeline.env import VirtualHomeEnv

PUTIN = "[PUTIN] <plate> (2001) <microwave> (297)"  # infeasible before the microwave is opened
AT_OPEN = tuple(short(a) for a in EXPERT[:3])  # the history when the expert would open the microwave


@pytest.fixture
def episode(apartment1):
    return make_episode(apartment1)


def _agent(method, planner, env, params=None, quality=None, **kw):
    critics = {"feasibility": TruthFeasibility(env), "quality": quality or TableQuality(default=8.0)}
    return make_agent(
        method, planner, critics, params or ev_params(), **{"tau": 5.0, "beta": 1.0, "n_candidates": 1, **kw}
    ), critics


def _sent(rec):
    return [s.action for s in rec.step_records if s.action is not None]


def _injecting_planner():
    """Proposes the premature putin at the open-microwave step; reconsiders once told it is infeasible."""

    def reconsider(ctx):
        if any(f.startswith("infeasible:") for f in ctx.feedback):
            return [(EXPERT[3], 0.0)]
        return None

    return ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1), (EXPERT[3], -1.0)]}, on_feedback=reconsider)


def test_ddcg_never_sends_an_action_its_cf_rejects_and_the_feedback_reaches_the_planner(episode):
    env, planner = VirtualHomeEnv(), _injecting_planner()
    agent, critics = _agent("ddcg", planner, env)
    rec = rollout(episode, agent, max_steps=70, seed=0, env=env)
    assert rec.success and rec.n_sent == rec.n_executed == len(EXPERT) and not rec.any_failure
    step = rec.step_records[3]
    assert [p.verdict for p in step.proposals] == ["infeasible", "chosen"] and step.proposals[0].p_feasible == 0.0
    assert step.feedback == ["infeasible: putin plate(2001) microwave(297)"]
    assert (
        "propose",
        episode.goal_text,
        AT_OPEN,
        ("infeasible: putin plate(2001) microwave(297)",),
        1,
    ) in planner.calls
    for s in rec.step_records:  # at no step was the action sent one that C_F rejected at that state
        assert s.action not in {p.action for p in s.proposals if p.verdict == "infeasible"}
    assert rec.rejected_cf == 1 and rec.critic_calls > 0 and rec.critic_texts >= rec.critic_calls


def test_without_cf_the_infeasible_proposal_is_sent(episode):
    env, planner = VirtualHomeEnv(), _injecting_planner()
    agent, _ = _agent("ddcg_no_cf", planner, env, ev_params(sim_feedback=False))
    rec = rollout(episode, agent, max_steps=10, seed=0, env=env)
    assert agent.method == "ddcg_no_cf"
    step = rec.step_records[3]
    assert step.action == PUTIN and step.outcome == "failed" and step.proposals[0].verdict == "chosen"
    # nothing tells the planner why, so it proposes the same action at the same state until the limit
    assert rec.stop_reason == "step_limit" and rec.failures_by_error_type == {"afford": 7}
    assert all(p.p_feasible is None for s in rec.step_records for p in s.proposals)  # C_F never asked


def test_a_simulator_failure_is_fed_back_and_the_failed_action_is_not_sent_again(episode):
    """sim_feedback (default): after PUTIN fails, the next step's planner call carries the simulator's message,
    the planner's repeat of PUTIN is not judged or sent, and the next candidate is; once an action executes the
    memory is cleared."""
    env = VirtualHomeEnv()
    planner = ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1), (EXPERT[3], -1.0)]})
    agent, critics = _agent("ddcg_no_cf", planner, env, n_candidates=2)
    rec = rollout(episode, agent, max_steps=70, seed=0, env=env)
    failed = [s for s in rec.step_records if s.outcome == "failed"]
    assert [s.action for s in failed] == [PUTIN] and rec.failures_by_error_type == {"afford": 1}
    after = rec.step_records[rec.step_records.index(failed[0]) + 1]
    assert [p.verdict for p in after.proposals] == ["failed_before", "chosen"] and after.action == EXPERT[3]
    assert after.feedback and after.feedback[0].startswith("failed: putin plate(2001) microwave(297): ")
    assert all(not s.feedback for s in rec.step_records[rec.step_records.index(after) + 1 :])  # cleared once one ran
    assert rec.success


def test_without_sim_feedback_the_failed_action_is_sent_again(episode):
    env = VirtualHomeEnv()
    planner = ScriptedPlanner(table={AT_OPEN: [(PUTIN, -0.1), (EXPERT[3], -1.0)]})
    agent, _ = _agent("ddcg_no_cf", planner, env, ev_params(sim_feedback=False), n_candidates=2)
    rec = rollout(episode, agent, max_steps=10, seed=0, env=env)
    assert rec.failures_by_error_type == {"afford": 7} and not rec.success


def test_low_quality_feedback_names_the_score_and_tau(episode):
    env = VirtualHomeEnv()
    detour = "[WALK] <bathroom> (1)"
    planner = ScriptedPlanner(table={(): [(detour, 0.0)]}, on_feedback=lambda ctx: [(EXPERT[0], 0.0)])
    agent, _ = _agent("ddcg", planner, env, quality=TableQuality({short(detour): 2.0}), tau=5.0)
    rec = rollout(episode, agent, max_steps=70, seed=0, env=env)
    assert rec.step_records[0].feedback == ["low quality (score 2.0 < 5): walk bathroom(1)"]
    assert rec.step_records[0].proposals[0].verdict == "low_quality" and rec.rejected_cq == 1
    assert rec.success and detour not in _sent(rec)


def test_without_cq_quality_is_never_asked_and_low_quality_actions_pass(episode):
    env = VirtualHomeEnv()
    detour = "[WALK] <bathroom> (1)"
    q = TableQuality({short(detour): 0.0})
    planner = ScriptedPlanner(table={(): [(detour, 0.0)]})
    agent, _ = _agent("ddcg_no_cq", planner, env, quality=q)
    rec = rollout(episode, agent, max_steps=70, seed=0, env=env)
    assert _sent(rec)[0] == detour and q.calls == 0 and rec.success


def test_retries_are_bounded_then_best_rejected_sends_the_best_cf_passed_proposal(episode):
    env = VirtualHomeEnv()
    a, b = "[WALK] <bathroom> (1)", "[WALK] <kitchen_counter> (230)"  # both feasible, both under tau
    planner = ScriptedPlanner(table={(): [(a, -0.1), (b, -0.2), (PUTIN, -0.05)]})
    q = TableQuality({short(a): 3.0, short(b): 4.0, short(PUTIN): 9.9})
    agent, _ = _agent("ddcg", planner, env, params=ev_params(candidate_budget=5), quality=q, n_candidates=3, tau=5.0)
    rec = rollout(episode, agent, max_steps=70, seed=0, env=env)
    first = rec.step_records[0]
    assert first.planner_calls == 2  # round 2 asks for the 2 the budget leaves, gets nothing new, ends the step
    assert [c[4] for c in planner.calls[:2]] == [3, 2] and first.candidates_considered == 3
    assert first.fallback == "best_rejected" and first.action == b  # highest C_Q among those C_F passed; PUTIN never
    assert "highest C_Q" in first.reason
    assert [p.verdict for p in first.proposals[:3]] == ["low_quality", "low_quality", "infeasible"]
    assert all(p.verdict == "repeat" for p in first.proposals[3:])  # not scored again
    assert rec.fallbacks >= 1


def test_when_cf_rejects_everything_nothing_is_sent_and_idle_steps_run_to_the_step_limit(episode):
    env = VirtualHomeEnv()
    planner = ScriptedPlanner(table={(): [(PUTIN, 0.0)]})
    agent, _ = _agent("ddcg", planner, env, params=ev_params(candidate_budget=2))
    rec = rollout(episode, agent, max_steps=4, seed=0, env=env)
    assert rec.n_sent == 0 and rec.stop_reason == "step_limit" and rec.steps == 4
    assert [s.outcome for s in rec.step_records] == ["idle"] * 4
    assert all(s.fallback == "none_feasible" for s in rec.step_records)


# -- Eq. 3 ------------------------------------------------------------------------------------
A, B, C = "[WALK] <plate> (2001)", "[WALK] <microwave> (297)", "[GRAB] <microwave> (297)"
# A is more probable, B scores higher; C is most probable and best scored but infeasible.
EQ3_TABLE = {(): [(C, -0.01), (A, -0.1), (B, -2.0)]}
EQ3_Q = {short(A): 7.5, short(B): 9.5, short(C): 10.0}


@pytest.mark.parametrize("beta,expected", [(10.0, A), (0.5, B)])
def test_eq3_picks_argmax_of_pi_times_exp_q_over_beta_within_the_safe_set(episode, beta, expected):
    env = VirtualHomeEnv()
    agent, _ = _agent(
        "ddcg", ScriptedPlanner(table=EQ3_TABLE), env, quality=TableQuality(EQ3_Q), n_candidates=3, beta=beta, tau=5.0
    )
    rec = rollout(episode, agent, max_steps=1, seed=0, env=env)
    first = rec.step_records[0]
    assert first.action == expected
    verdicts = {p.action: p.verdict for p in first.proposals}
    assert verdicts[C] == "infeasible"
    w = {a: lp + EQ3_Q[short(a)] / beta for a, lp in [(A, -0.1), (B, -2.0)]}
    assert max(w, key=w.get) == expected and verdicts[expected] == "chosen"


def test_eq3_picks_neither_the_most_probable_nor_the_best_scored_when_their_product_says_so(episode):
    """Three feasible walks: P is the most probable, Q the best scored, M the argmax of log pi + C_Q/beta at
    beta 2 (P 3.4, Q 3.0, M 3.7). Ranking by pi alone sends P, by C_Q alone or by C_Q*beta sends Q."""
    p, q, m = "[WALK] <plate> (2001)", "[WALK] <microwave> (297)", "[WALK] <kitchen_counter> (230)"
    table = {(): [(p, -0.1), (m, -0.8), (q, -2.0)]}
    scores = TableQuality({short(p): 7.0, short(q): 10.0, short(m): 9.0})
    env = VirtualHomeEnv()
    agent, _ = _agent("ddcg", ScriptedPlanner(table=table), env, quality=scores, n_candidates=3, beta=2.0)
    first = rollout(episode, agent, max_steps=1, seed=0, env=env).step_records[0]
    assert first.action == m
    assert [pr.verdict for pr in first.proposals] == ["not_chosen", "chosen", "not_chosen"]


def test_without_cq_the_most_probable_safe_candidate_is_taken(episode):
    env = VirtualHomeEnv()
    agent, _ = _agent("ddcg_no_cq", ScriptedPlanner(table=EQ3_TABLE), env, n_candidates=3)
    rec = rollout(episode, agent, max_steps=1, seed=0, env=env)
    assert rec.step_records[0].action == A


def test_eq3_sampling_follows_the_reweighted_distribution():
    """selection='sample' draws from pi*exp(q/beta) normalised over the accepted set."""
    from pipeline.agents.ddcg import Entry
    from pipeline.records import ProposalRecord
    from pipeline.planners.base import Candidate

    agent = DDCGAgent(ScriptedPlanner(), object(), object(), tau=7.0, beta=1.0, **ddcg_kw(selection="sample"))
    agent.rng = np.random.default_rng(0)
    entries = [
        Entry("a", Candidate("a", None), ProposalRecord(0, "a", None, 0.0), math.log(0.5), 0, quality=0.0),
        Entry("b", Candidate("b", None), ProposalRecord(0, "b", None, 0.0), math.log(0.5), 1, quality=math.log(3.0)),
    ]
    picks = [agent.select(entries).key for _ in range(4000)]
    assert abs(picks.count("b") / len(picks) - 0.75) < 0.03  # 0.5*3 / (0.5*1 + 0.5*3)


def test_duplicate_texts_of_one_action_pool_their_probability(episode):
    env = VirtualHomeEnv()
    # B written twice (script and prompt form): pi(B) = 2 * e^-1.2 > pi(A) = e^-1.0
    table = {(): [(A, -1.0), (B, -1.2), ("walk('microwave(id:297)')", -1.2)]}
    agent, _ = _agent("ddcg_no_cq", ScriptedPlanner(table=table), env, n_candidates=3)
    rec = rollout(episode, agent, max_steps=1, seed=0, env=env)
    assert rec.step_records[0].action == B
    assert [p.verdict for p in rec.step_records[0].proposals] == ["not_chosen", "chosen", "duplicate"]


def test_make_agent_requires_the_critics_a_method_uses():
    N = N_CANDIDATES
    with pytest.raises(ValueError, match="feasibility"):
        make_agent(
            "ddcg", ScriptedPlanner(), {"quality": TableQuality()}, ev_params(), tau=7.0, beta=1.0, n_candidates=N
        )
    with pytest.raises(ValueError, match="quality"):
        make_agent("ddcg_no_cf", ScriptedPlanner(), {}, ev_params(), tau=7.0, beta=1.0, n_candidates=N)
    no_cq = make_agent(
        "ddcg_no_cq", ScriptedPlanner(), {"feasibility": object()}, ev_params(), tau=7.0, beta=1.0, n_candidates=N
    )
    assert no_cq.method == "ddcg_no_cq"
    with pytest.raises(ValueError, match="unknown method"):
        make_agent("gpt5", ScriptedPlanner(), {}, ev_params())
