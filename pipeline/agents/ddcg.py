"""DDCG online planning (paper §3.4, Algorithm 1) with the Eq. 3 selection (§3.1), and its ablations.

Per step, proposal rounds until the step's candidate budget is spent:
  1. the planner proposes n candidates (most probable first, with log pi_llm);
  2. C_F: a candidate with p_feasible < feasibility_threshold is rejected, and
     "infeasible: <action>" goes back to the planner (ctx.feedback);
  3. C_Q: a remaining candidate with score < tau is rejected, and
     "low quality (score x.x < tau): <action>" goes back to the planner;
  4. among the candidates that passed both, Eq. 3: weight pi_llm(a) * exp(C_Q(a)/beta) and take the
     argmax (or sample from the normalised weights, `selection="sample"`); that action is executed.
With n = 1 this is Algorithm 1 exactly. Applying τ before Eq. 3 (rather than Eq. 3 over the whole
safe set and then τ on its choice) means a candidate that passes both checks is never lost because
a better-weighted one failed τ; Eq. 3's support is still the safe set, as Lemma 3.1 requires.

Choices the paper leaves open, stated:
  - The candidate budget (params `evaluation.candidate_budget`, the same for every guided method): at most
    that many distinct candidates are considered in one step, over all its rounds; a round asks for
    min(n, what is left) and the rounds end when the budget is spent or a round brings nothing new.
  - Feedback accumulates over the rounds of one step and is cleared when the step ends.
  - A proposal already rejected at this step is not scored again (same state, same verdict).
  - Reconsidering: a chat model reads the feedback and proposes something else; the local
    policy cannot read text, but it drops the actions named in ctx.feedback from its beam
    (pipeline.planners.local), so each round brings new candidates.
  - Duplicate candidates (same parsed action, different text) are one action with
    pi(a) = sum of their probabilities.
  - Unparsable candidates go to the critics as raw text (C_F is trained on syntax-breaking
    negatives, §3.3); if a critic lets one through, the simulator's parser rejects it.
  - The episode ends as LID's does (pipeline.agents.base.EPISODE_END): the planner is never offered a stop.
  - The simulator's answer (`sim_feedback`, on in params.yaml, for DDCG, its ablations and DGAP alike):
    the critics judge before execution, but a closed-loop agent also sees whether what it sent
    executed. After a failure, "failed: <action>: <simulator message>" joins the feedback of the
    next steps and the failed action is not proposed to the critics or sent again until an action
    executes: a failed action leaves the state unchanged, so it would fail again. Without this, a
    deterministic planner that gets one action past C_F wrongly re-sends it until the step limit.
  - When the budget is spent and nothing passed: send the rejected proposal that C_F passed with the
    highest C_Q score (ties: higher pi_llm). A proposal C_F rejected is never sent (d = 0 in Eq. 1): if C_F
    passed none, the step is idle (nothing sent, a step spent). DGAP does the same with its one score.
Ablations, each removing exactly its component (same budget, rounds, fallback rule and step limit):
use_cf=False (w/o C_F: every candidate counts as C_F-passed; τ filter and Eq. 3 over all of them);
use_cq=False (w/o C_Q: Eq. 3 without its C_Q term, i.e. the most probable safe candidate; nothing is
C_Q-rejected, so the fallback finds no C_F-passed reject); sim_feedback=False (`ddcg_no_sim`: the
simulator's failures are not read, so a failed action may be sent again).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.agents.base import (
    AgentBase,
    Decision,
    FailureMemory,
    Turn,
    proposal_record,
    send_top,
)
from pipeline.planners.base import Candidate, PlannerContext
from pipeline.records import ProposalRecord, StepRecord


@dataclass
class Entry:
    """One distinct action proposed this step, with what the critics said about it."""

    key: str
    cand: Candidate
    rec: ProposalRecord
    logprob: float
    order: int  # position among this round's distinct candidates (most probable first)
    p_feasible: float | None = None
    quality: float | None = None
    passed_cf: bool = True


def _key(c: Candidate) -> str:
    return c.action.script() if c.action is not None else "text:" + c.text.strip()


class GuidedAgent(AgentBase):
    """The propose / judge / retry / fallback loop shared by DDCG (two critics) and DGAP (one)."""

    def __init__(
        self,
        planner,
        *,
        # params.yaml owns these (planner.num_candidates, evaluation.candidate_budget, .selection,
        # .sim_feedback; registry.make_agent passes them): no second default here. timeout_s=None (no limit)
        # is the library's own; make_agent always passes evaluation.planner_timeout_s
        n_candidates: int,
        budget: int,
        selection: str,
        sim_feedback: bool,
        timeout_s: float | None = None,
    ):
        super().__init__(planner, timeout_s=timeout_s)
        if selection not in ("argmax", "sample"):
            raise ValueError(f"selection must be 'argmax' or 'sample', got {selection!r}")
        if n_candidates < 1 or budget < 1:
            raise ValueError("need n_candidates >= 1 and budget >= 1")
        self.n, self.budget, self.selection = n_candidates, budget, selection
        self.sim_feedback = bool(sim_feedback)
        self._sent: Candidate | None = None
        self._memory = FailureMemory()  # stays empty without sim_feedback

    def reset(self, episode, rng):
        super().reset(episode, rng)
        self._sent, self._memory = None, FailureMemory()

    def _read_result(self, turn: Turn) -> None:
        sent, self._sent = self._sent, None
        if self.sim_feedback and sent is not None and turn.last_result is not None:
            self._memory.update(_key(sent), self.action_text(sent), turn.last_result)

    def _send(self, c: Candidate, reason: str = "") -> Decision:
        self._sent = c
        return Decision(action=send_top(c), reason=reason)

    def pass_scores(
        self, entries: list[Entry], scores, threshold: float, verdict: str, feedback: str
    ) -> tuple[list[Entry], list[str]]:
        """Record each entry's score; keep those at or above `threshold`. The others get `verdict` and a feedback
        line, `feedback` formatted with the score `s` and the threshold `need`, then the action."""
        accepted, lines = [], []
        for e, s in zip(entries, scores):
            e.quality = e.rec.quality = float(s)
            if s >= threshold:
                accepted.append(e)
            else:
                e.rec.verdict = verdict
                lines.append(feedback.format(s=s, need=threshold) + self.action_text(e.cand))
        return accepted, lines

    # -- hooks --------------------------------------------------------------------------------
    def judge(self, ctx: PlannerContext, pool: list[Entry], rec: StepRecord) -> tuple[list[Entry], list[str]]:
        """Score the pool; return the accepted entries and the feedback strings for the rejected."""
        raise NotImplementedError

    def log_weight(self, e: Entry) -> float:
        raise NotImplementedError

    def fallback_pick(self, rejected: list[Entry]) -> tuple[Entry | None, str]:
        raise NotImplementedError

    # -- the loop ------------------------------------------------------------------------------
    def select(self, accepted: list[Entry]) -> Entry:
        w = np.array([self.log_weight(e) for e in accepted])
        if self.selection == "argmax" or len(accepted) == 1:
            return accepted[int(np.argmax(w))]  # first maximum: ties go to the more probable
        p = np.exp(w - w.max())
        return accepted[int(self.rng.choice(len(accepted), p=p / p.sum()))]

    def act(self, turn: Turn, rec: StepRecord) -> Decision:
        self._read_result(turn)
        feedback: list[str] = list(self._memory.notes)
        considered: set[str] = set()  # every distinct candidate this step, whatever its verdict
        rejected: list[Entry] = []
        attempt = 0
        while len(considered) < self.budget:
            ctx = self.context(turn, feedback)
            cands = self.propose(ctx, min(self.n, self.budget - len(considered)), rec)
            precs = [proposal_record(c, attempt) for c in cands]
            rec.proposals.extend(precs)
            attempt += 1
            pool: dict[str, Entry] = {}
            before = len(considered)
            for c, p in zip(cands, precs):
                key = _key(c)
                if key in pool:
                    p.verdict = "duplicate"
                    pool[key].logprob = float(np.logaddexp(pool[key].logprob, c.logprob))
                elif key in considered:
                    p.verdict = "repeat"
                elif len(considered) >= self.budget:
                    p.verdict = "over_budget"
                elif key in self._memory.keys:
                    p.verdict = "failed_before"
                    considered.add(key)
                else:
                    pool[key] = Entry(key, c, p, float(c.logprob), len(pool))
                    considered.add(key)
            if len(considered) == before:  # the planner has nothing new for this state
                break
            if not pool:
                continue
            entries = list(pool.values())
            accepted, fb = self.judge(ctx, entries, rec)
            if accepted:
                chosen = self.select(accepted)
                for e in accepted:
                    e.rec.verdict = "chosen" if e is chosen else "not_chosen"
                return self._send(chosen.cand)
            rejected.extend(entries)
            feedback.extend(f for f in fb if f not in feedback)

        # the budget is spent and nothing passed: the best rejected proposal that C_F passed
        pick, why = self.fallback_pick(rejected)
        if pick is None:
            rec.fallback = "none_feasible"
            return Decision(reason=why)
        rec.fallback = "best_rejected"
        return self._send(pick.cand, f"nothing passed; fallback sends {why}: {self.action_text(pick.cand)}")


class DDCGAgent(GuidedAgent):
    """DDCG: C_F as a hard filter, C_Q as a threshold and as the reward of Eq. 3."""

    def __init__(
        self,
        planner,
        feasibility=None,
        quality=None,
        *,
        tau: float,  # C_Q's threshold and Eq. 3's temperature: chosen by `tune`, no default here
        beta: float,
        use_cf: bool = True,
        use_cq: bool = True,
        feasibility_threshold: float,  # params' evaluation.feasibility_threshold, then tuned: no default here
        **kw,
    ):
        super().__init__(planner, **kw)
        if use_cf and feasibility is None:
            raise ValueError("DDCG with C_F needs a feasibility critic")
        if use_cq and quality is None:
            raise ValueError("DDCG with C_Q needs a quality critic")
        if beta <= 0:
            raise ValueError("beta must be positive")
        self.cf, self.cq = feasibility, quality
        self.tau, self.beta, self.use_cf, self.use_cq = float(tau), float(beta), use_cf, use_cq
        self.threshold = float(feasibility_threshold)
        self.method = (
            "ddcg" if use_cf and use_cq else "ddcg_no_cf" if use_cq else "ddcg_no_cq" if use_cf else "ddcg_no_critics"
        )

    def judge(self, ctx, pool, rec):
        texts = [self.critic_input(ctx, e.cand) for e in pool]
        feedback = []
        safe = list(pool)
        if self.use_cf:
            pf = self.p_feasible(self.cf, texts, rec)
            safe = []
            for e, p in zip(pool, pf):
                e.p_feasible = e.rec.p_feasible = float(p)
                e.passed_cf = bool(p >= self.threshold)
                if e.passed_cf:
                    safe.append(e)
                else:
                    e.rec.verdict = "infeasible"
                    feedback.append(f"infeasible: {self.action_text(e.cand)}")
        if not self.use_cq:
            return safe, feedback
        text_of = {e.key: t for e, t in zip(pool, texts)}
        q = self.quality(self.cq, [text_of[e.key] for e in safe], rec)
        accepted, low = self.pass_scores(safe, q, self.tau, "low_quality", "low quality (score {s:.1f} < {need:g}): ")
        return accepted, feedback + low

    def log_weight(self, e: Entry) -> float:
        """log of Eq. 3's unnormalised weight: log pi_llm(a) + C_Q(a)/beta (w/o C_Q: log pi_llm(a))."""
        return e.logprob + (e.quality / self.beta if self.use_cq and e.quality is not None else 0.0)

    def fallback_pick(self, rejected):
        if not rejected:
            return None, "every proposal had failed before at this state"
        eligible = [e for e in rejected if e.passed_cf and e.quality is not None]
        if not eligible:
            return None, "no proposal passed C_F, and a C_F-rejected action is never sent"
        best = max(eligible, key=lambda e: (e.quality, e.logprob, -e.order))
        return best, f"the C_F-passed proposal with the highest C_Q score ({best.quality:.1f})"
