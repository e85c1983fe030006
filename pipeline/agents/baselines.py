"""The closed-loop Table 2 baselines on the same Planner interface, episodes and step limit as DDCG (LID alone:
pipeline.agents.lid; LID with its check: pipeline.agents.lid_checked; the open-loop program methods, ProgPrompt and
Tree-Planner: pipeline.agents.open_loop).

Several originals are defined by their prompts (DGAP's and MLDT's prompts, Inner Monologue's feedback
transcript). The chat backends get those prompts through the planner's
templates (ctx.goal_text, ctx.feedback, propose_plan); the local policy has no prompt, so each class
here implements the closest faithful form as control flow around `propose` / `propose_plan`.
Each docstring states what differs from the original.
"""

from __future__ import annotations

from pipeline.agents.base import (
    AgentBase,
    Decision,
    FailureMemory,
    Turn,
    candidate_key,
    record_proposals,
    send_top,
)
from pipeline.agents.ddcg import Entry, GuidedAgent
from pipeline.env.goals import RELATIONS, Goal, Predicate
from pipeline.planners.base import Candidate
from pipeline.records import StepRecord


# ---------------------------------------------------------------------------------------------
class InnerMonologueAgent(AgentBase):
    """Inner Monologue (Huang et al. 2022): closed loop with the simulator's success/failure feedback.

    After a failed action, "failed: <action>: <simulator message>" goes into ctx.feedback for the
    next proposals and stays there until an action executes (the state changes). The chat
    backends' replanning template shows it to the model. The local policy cannot read text, so
    (`exclude_failed`) after a failure the agent asks for `n_candidates` (the candidate budget) and sends
    the most probable one that has not already failed at this state: what the feedback tells a reader.
    Differences: no scene descriptor or human feedback (only success detection, from the simulator, not a
    learned detector); failures only, no "success" messages."""

    method = "inner_monologue"

    def __init__(self, planner, *, n_candidates: int, exclude_failed: bool = True, timeout_s: float | None = None):
        # n_candidates: params' evaluation.candidate_budget (registry.make_agent), no default here
        super().__init__(planner, timeout_s=timeout_s)
        self.n, self.exclude_failed = n_candidates, exclude_failed

    def reset(self, episode, rng):
        super().reset(episode, rng)
        self._memory = FailureMemory()
        self._sent: Candidate | None = None

    def act(self, turn: Turn, rec: StepRecord) -> Decision:
        if self._sent is not None and turn.last_result is not None:
            self._memory.update(candidate_key(self._sent), self.action_text(self._sent), turn.last_result)
        self._sent = None
        failed = self._memory.keys
        n = self.n if (failed and self.exclude_failed) else 1
        cands = self.propose(self.context(turn, self._memory.notes), n, rec)
        precs = record_proposals(rec, cands)
        pick = 0
        if self.exclude_failed:
            fresh = [i for i, c in enumerate(cands) if candidate_key(c) not in failed]
            pick = fresh[0] if fresh else 0
            for i in range(pick):
                precs[i].verdict = "repeat"
        precs[pick].verdict = "chosen" if cands[pick].action is not None else "sent_unparsed"
        for p in precs[pick + 1 :]:
            p.verdict = "unused"
        self._sent = cands[pick]
        return Decision(action=send_top(cands[pick]))


# ---------------------------------------------------------------------------------------------
class DGAPAgent(GuidedAgent):
    """DGAP (discriminator-guided action planning): one regressor scoring 0-10, trained on the same
    synthesized data with feasibility and quality confounded in one score (the paper's contrast).

    Each round: score the candidates; those with score >= threshold pass, the others get one
    undifferentiated feedback, "low score (x.x < thr): <action>", that does not say whether the action
    was impossible or merely poor. DGAP's paper leaves the choice among passing candidates open, so it
    takes DDCG's: Eq. 3 with its one score in place of C_Q, argmax of log pi_llm(a) + score(a)/beta, with
    DDCG's beta. Everything else is DDCG's too: candidate budget, rounds, simulator feedback, the episode
    end and the fallback (the highest-scored rejected proposal, since DGAP has no hard constraint). So
    Table 2's DGAP row differs from DDCG in one thing: one confounded score instead of two decoupled ones.
    Differences from the original: its discriminator is trained on its own LLM-generated data and its score
    is shown to the LLM in the prompt; here the score reaches the planner as the feedback string."""

    method = "dgap"

    def __init__(self, planner, discriminator, *, threshold: float, beta: float, **kw):
        super().__init__(planner, **kw)
        if discriminator is None:
            raise ValueError("DGAP needs its discriminator (critics['dgap'])")
        if beta <= 0:
            raise ValueError("beta must be positive")
        self.disc, self.threshold, self.beta = discriminator, float(threshold), float(beta)

    def judge(self, ctx, pool, rec):
        q = self.quality(self.disc, [self.critic_input(ctx, e.cand) for e in pool], rec)
        return self.pass_scores(pool, q, self.threshold, "low_score", "low score ({s:.1f} < {need:g}): ")

    def log_weight(self, e: Entry) -> float:
        """Eq. 3 as DDCG uses it, with DGAP's one score in place of C_Q."""
        return e.logprob + e.quality / self.beta

    def fallback_pick(self, rejected):
        if not rejected:
            return None, "every proposal had failed before at this state"
        best = max(rejected, key=lambda e: (e.quality, e.logprob, -e.order))
        return best, f"the rejected proposal with the highest score ({best.quality:.1f})"


# ---------------------------------------------------------------------------------------------
def _subgoal_order(goal: Goal) -> list[Predicate]:
    """Task level: relations first (objects to place), then container/appliance states, each in
    the goal's order (closing or switching on a target before filling it would undo itself)."""
    return [p for p in goal.predicates if p.kind in RELATIONS] + [p for p in goal.predicates if p.kind not in RELATIONS]


class MLDTAgent(AgentBase):
    """MLDT (Wu et al. 2024): goal -> task -> action decomposition.

    Goal level: the goal's predicates are the sub-goals, ordered relations first, then state
    predicates (`_subgoal_order`). Task level: the planner gets one sub-goal at a time as
    ctx.goal / ctx.goal_text / ctx.goal_classes (e.g. "put 2 plate inside the dishwasher(150)") and
    proposes actions step by step with fresh observations; the agent moves on to the next sub-goal
    when Predicate.holds says the current one holds. The episode ends as every closed-loop method's
    (EPISODE_END): the planner is not offered a stop.
    With a one-predicate goal the decomposition is the identity and MLDT is the planner alone (LID).
    Differences: the original decomposes with LLM prompts at all three levels and writes each task's
    action plan open loop; here the goal and task levels are rule-based (the local policy cannot be
    prompted), actions are proposed closed loop, and whether a sub-goal holds is read from the
    simulator (a success detector the original does not have)."""

    method = "mldt"

    def reset(self, episode, rng):
        super().reset(episode, rng)
        self._order = _subgoal_order(episode.goal)

    def subgoal(self, state) -> tuple[int, Predicate] | None:
        """The first sub-goal, in task order, that does not hold (None: the whole goal holds)."""
        for i, p in enumerate(self._order):
            if not p.holds(state):
                return i, p
        return None

    def act(self, turn: Turn, rec: StepRecord) -> Decision:
        current = self.subgoal(turn.snapshot.state)
        if current is None:  # rollout ends an episode whose goal holds before asking; kept for safety
            return Decision(stop="goal", reason="every sub-goal holds")
        i, pred = current
        ctx = self.context(
            turn, goal=Goal((pred,)), goal_text=pred.text(), goal_classes={c for c in (pred.obj, pred.target) if c}
        )
        rec.goal_text = ctx.goal_text
        cands = self.propose(ctx, 1, rec)
        precs = record_proposals(rec, cands)
        for p in precs[1:]:
            p.verdict = "unused"
        precs[0].verdict = "chosen" if cands[0].action is not None else "sent_unparsed"
        return Decision(action=send_top(cands[0]), reason=f"sub-goal {i + 1}/{len(self._order)}: {pred.text()}")
