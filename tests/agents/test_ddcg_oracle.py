"""DDCG with oracle critics: the simulator's verdict as C_F and the progress label as C_Q, read from each turn's
state, behind a planner that ranks infeasible actions and detours above the expert's."""

import pytest
from tests.agents.agent_fakes import ev_params

from pipeline.agents.registry import make_agent
from pipeline.agents.rollout import rollout
from pipeline.agents.oracle import OracleDDCGAgent
from pipeline.critics.synthesis import other_actions
from pipeline.env.parser import parse_action
from pipeline.planners.base import Candidate
from pipeline.tasks.expert import expert_next_action
from pipeline.text import short_action
from tests.fixtures import kitchen_episode

# often refused in the kitchen episodes: put into the closed microwave, grab a counter, open a table
TRAPS = ["[PUTIN] <plate> (901) <microwave> (297)", "[GRAB] <kitchen_counter> (230)", "[OPEN] <table> (226)"]


class DistractedPlanner:
    """Replays the history in its own copy of the episode and proposes, most probable first: up to two actions
    the simulator refuses there, one feasible action that is not the expert's, then the expert's next action."""

    name = "distracted"

    def __init__(self, episode):
        self.episode = episode

    def propose(self, ctx, n=4):
        env, _ = self.episode.make_env()
        for line in ctx.history:
            assert env.step(line).executed
        expert = expert_next_action(self.episode, env)
        bad = [t for t in TRAPS if not env.is_feasible(t)][:2]
        other = next(a for a in other_actions(env, env.observe()) if a != expert and env.is_feasible(a))
        texts = [*bad, short_action(other), short_action(expert)]
        return [Candidate(t, parse_action(t), -float(i)) for i, t in enumerate(texts)][:n]

    def propose_plan(self, ctx, max_steps):  # pragma: no cover - not used by DDCG
        raise NotImplementedError


@pytest.mark.parametrize("episode", [kitchen_episode(1, "oracle-1"), kitchen_episode(2, "oracle-2", into="table")])
def test_ddcg_with_oracle_critics_sends_only_feasible_actions_and_solves_the_episode(episode):
    agent = make_agent("ddcg_oracle", DistractedPlanner(episode), {}, ev_params(), tau=7.0, beta=1.0, n_candidates=4)
    assert isinstance(agent, OracleDDCGAgent) and agent.method == "ddcg_oracle"
    rec = rollout(episode, agent, max_steps=30, seed=0)
    assert rec.method == "ddcg_oracle" and rec.success and rec.stop_reason == "goal"
    assert rec.n_sent == rec.n_executed and not rec.any_failure and rec.agent_errors == 0
    assert rec.rejected_cf > 0 and rec.rejected_cq > 0  # the traps and the detours were proposed, and turned down
    verdicts = [p.verdict for s in rec.step_records for p in s.proposals]
    assert "infeasible" in verdicts and "low_quality" in verdicts
    # the planner alone sends its top-ranked trap and never gets past it
    lid = rollout(episode, make_agent("lid", DistractedPlanner(episode), {}, ev_params()), max_steps=10, seed=0)
    assert not lid.success and lid.n_executed < lid.n_sent


class AllFeasible:
    """A learned C_F stand-in that passes everything."""

    def __init__(self):
        self.calls = 0

    def p_feasible(self, texts):
        self.calls += 1
        return [1.0] * len(texts)


class FlatQuality:
    """A learned C_Q stand-in that scores every candidate alike."""

    def __init__(self):
        self.calls = 0

    def score(self, texts):
        self.calls += 1
        return [8.0] * len(texts)


def test_each_decomposition_row_uses_exactly_one_oracle_critic():
    """ddcg_oracle_cf: the oracle judges feasibility, the learned C_Q quality; ddcg_oracle_cq the reverse."""
    episode = kitchen_episode(1, "split-1")
    learned_cf, learned_cq = AllFeasible(), FlatQuality()
    critics = {"feasibility": learned_cf, "quality": learned_cq}
    cf_row = make_agent(
        "ddcg_oracle_cf", DistractedPlanner(episode), critics, ev_params(), tau=7.0, beta=1.0, n_candidates=4
    )
    cq_row = make_agent(
        "ddcg_oracle_cq", DistractedPlanner(episode), critics, ev_params(), tau=7.0, beta=1.0, n_candidates=4
    )
    assert cf_row.cf is cf_row.oracle and cf_row.cq is learned_cq and cf_row.method == "ddcg_oracle_cf"
    assert cq_row.cf is learned_cf and cq_row.cq is cq_row.oracle and cq_row.method == "ddcg_oracle_cq"

    rec = rollout(episode, cf_row, max_steps=30, seed=0)
    verdicts = {p.verdict for s in rec.step_records for p in s.proposals}
    assert learned_cq.calls > 0 and learned_cf.calls == 0
    assert "infeasible" in verdicts and "low_quality" not in verdicts  # the flat C_Q passes every detour
    learned_cq.calls = 0
    rec = rollout(episode, cq_row, max_steps=30, seed=0)
    verdicts = {p.verdict for s in rec.step_records for p in s.proposals}
    assert learned_cf.calls > 0 and learned_cq.calls == 0
    assert "infeasible" not in verdicts and "low_quality" in verdicts  # the oracle C_Q turns down the traps


@pytest.mark.parametrize(("method", "missing"), [("ddcg_oracle_cf", "quality"), ("ddcg_oracle_cq", "feasibility")])
def test_a_decomposition_row_needs_its_learned_critic(method, missing):
    critics = {"feasibility": AllFeasible(), "quality": FlatQuality()}
    del critics[missing]
    with pytest.raises(ValueError, match=f"needs critics\\[{missing!r}\\]"):
        make_agent(
            method, DistractedPlanner(kitchen_episode(1, "x")), critics, ev_params(), tau=7.0, beta=1.0, n_candidates=4
        )


def test_an_oracle_cq_judges_at_its_own_threshold_and_a_learned_one_at_the_tuned_tau():
    """The progress label's scale is not the learned C_Q's: an oracle C_Q passes a candidate as short as the
    expert's (label 9) and rejects a detour (6), whatever tau tune chose for the learned C_Q."""
    from pipeline.agents.oracle import ORACLE_TAU
    from pipeline.critics.oracle import progress_from_extra_steps

    assert progress_from_extra_steps(1.0) < ORACLE_TAU <= progress_from_extra_steps(0.0)
    episode = kitchen_episode(1, "oracle-tau")
    critics = {"feasibility": object(), "quality": object()}
    built = {
        m: make_agent(m, DistractedPlanner(episode), critics, ev_params(), tau=5.4, beta=1.0, n_candidates=4)
        for m in ("ddcg_oracle", "ddcg_oracle_cq", "ddcg_oracle_cf")
    }
    assert {m: a.tau for m, a in built.items()} == {
        "ddcg_oracle": ORACLE_TAU,
        "ddcg_oracle_cq": ORACLE_TAU,
        "ddcg_oracle_cf": 5.4,
    }
