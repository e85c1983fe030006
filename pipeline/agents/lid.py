"""LID-style: the LM policy alone (Li et al. 2022's fine-tuned LM policy), the agent DAgger rolls out too."""

from __future__ import annotations

from pipeline.agents.base import AgentBase, Decision, Turn, proposal_record, send_top
from pipeline.records import StepRecord


class LIDAgent(AgentBase):
    """Each step the planner's most probable proposal is sent as it is, unparsable text included (the
    simulator's parser rejects it: an infeasible step). The next step sees a fresh observation and
    the executed history; failures are not fed back, so a deterministic policy that fails once at a
    state fails again there. Differences: LID's active data gathering (ADG) and its pretrained
    GPT-2 initialisation are not reproduced; the policy is whatever planner is plugged in."""

    method = "lid"

    def act(self, turn: Turn, rec: StepRecord) -> Decision:
        cands = self.propose(self.context(turn), 1, rec)
        precs = [proposal_record(c, 0) for c in cands]
        rec.proposals.extend(precs)
        for p in precs[1:]:
            p.verdict = "unused"
        precs[0].verdict = "chosen" if cands[0].action is not None else "sent_unparsed"
        return Decision(action=send_top(cands[0]))
