"""LID as its authors evaluated it: the LM policy's action passes a precondition check before it is sent.

In LID's interactive evaluation (`behavior_cloning/interactive_interface.py`, `sample_action`, with
`model_exploration_p = 1`), the policy's argmax action is first checked by hand-written rules
(`check_logical_before_unity`, `can_perform_action`): the object is in the observation; a grabbed object is
grabbable, not already held and close; a put's target is close, of the right kind and, for putin, open;
open/close/switchon change the object's state; a put follows a grab of that object; a walk to an object the
agent is already close to is refused. A refused action is resampled from the policy's distribution, and after
50 resamples a random action from the valid action space is drawn, until one passes. Only then is it sent.
The DDCG paper's LID-ADG row comes from that protocol.

Here: the check is the simulator's own precondition check from the current state (the rules above are a
hand-written copy of it), plus LID's refusal of a walk to an object already close. The policy's top proposal is
checked first, then its `n_candidates`-wide beam in order (a deterministic stand-in for resampling), then
random walks to a room or a visible object (LID's random valid action, restricted to the one verb that needs
no precondition). The beam is as wide as the candidate budget (`n_candidates`), so at most that many distinct
proposals are checked in a step; the random walk is the fallback, counted in `fallbacks`. Like LID's own
loop, the episode ends only when the goal holds or at the step limit (base.EPISODE_END).
"""

from __future__ import annotations

from pipeline.agents.base import (
    AgentBase,
    Decision,
    Turn,
    proposal_record,
    send_top,
)
from pipeline.agents.walks import walk_targets
from pipeline.agents.base import candidate_key
from pipeline.env.actions import Action
from pipeline.env.environment import VirtualHomeEnv
from pipeline.planners.base import Candidate
from pipeline.records import StepRecord

RANDOM_TRIES = 20  # random walks drawn before the agent gives up and sends the top proposal


class LIDCheckedAgent(AgentBase):
    method = "lid_checked"

    def __init__(self, planner, *, n_candidates: int, timeout_s: float | None = None):
        # n_candidates: params' evaluation.candidate_budget (registry.make_agent), no default here
        super().__init__(planner, timeout_s=timeout_s)
        self.n = n_candidates
        self.env = VirtualHomeEnv()

    def reset(self, episode, rng):
        super().reset(episode, rng)
        episode.make_env(self.env)

    def passes(self, c: Candidate, turn: Turn) -> bool:
        """LID's check: the simulator would execute it, and it is no walk to an object already close."""
        if c.action is None:
            return False
        a = c.action
        if a.verb == "WALK" and a.ids and a.ids[0] in turn.observation.close:
            return False
        return self.env.is_feasible(a)

    def _random_walk(self, turn: Turn) -> Action | None:
        targets = walk_targets(turn.observation)
        for _ in range(min(RANDOM_TRIES, len(targets))):
            a = targets[int(self.rng.integers(len(targets)))]
            if self.env.is_feasible(a):
                return a
        return None

    def act(self, turn: Turn, rec: StepRecord) -> Decision:
        self.env.restore(turn.snapshot.state)
        ctx = self.context(turn)
        first = self.propose(ctx, 1, rec)
        precs = [proposal_record(c, 0) for c in first]
        rec.proposals.extend(precs)
        for p in precs[1:]:
            p.verdict = "unused"
        if self.passes(first[0], turn):
            precs[0].verdict = "chosen"
            return Decision(action=first[0].action)
        precs[0].verdict = "infeasible"
        tried = {candidate_key(first[0])}
        wide = self.propose(ctx, self.n, rec)
        wprecs = [proposal_record(c, 1) for c in wide]
        rec.proposals.extend(wprecs)
        for p in wprecs:
            p.verdict = "unused"  # what is left after the chosen one
        for c, p in zip(wide, wprecs):
            if candidate_key(c) in tried:
                p.verdict = "duplicate"
                continue
            if len(tried) >= self.n:  # the top proposal came from outside this beam: the budget is spent
                p.verdict = "over_budget"
                continue
            tried.add(candidate_key(c))
            if self.passes(c, turn):
                p.verdict = "chosen"
                return Decision(action=c.action, reason="the top proposal failed LID's check")
            p.verdict = "infeasible"
        walk = self._random_walk(turn)
        if walk is not None:
            rec.proposals.append(proposal_record(Candidate(str(walk), walk), 2))
            rec.proposals[-1].verdict = "random_walk"
            rec.fallback = "random_walk"
            return Decision(action=walk, reason=f"no proposal of {self.n} passed LID's check: a random valid walk")
        rec.fallback = "sent_top"
        return Decision(action=send_top(first[0]), reason="nothing passed LID's check")
