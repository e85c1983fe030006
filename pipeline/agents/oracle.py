"""DDCG with oracle critics (ours, an upper bound): the same planner, loop and fallback, with C_F the simulator's
verdict and C_Q the progress label (pipeline.critics.oracle.OracleCritics), both read from the turn's state."""

from __future__ import annotations

from pipeline.agents.ddcg import DDCGAgent
from pipeline.critics.oracle import OracleCritics


class OracleDDCGAgent(DDCGAgent):
    """`DDCGAgent` whose two critics are one `OracleCritics`, given the episode at `reset` and each turn's
    snapshot state before the turn is judged."""

    def __init__(self, planner, oracle: OracleCritics | None = None, **kw):
        oracle = oracle or OracleCritics()
        super().__init__(planner, oracle, oracle, use_cf=True, use_cq=True, **kw)
        self.oracle = oracle
        self.method = "ddcg_oracle"

    def reset(self, episode, rng):
        super().reset(episode, rng)
        self.oracle.reset(episode)

    def act(self, turn, rec):
        self.oracle.see(turn.snapshot.state)
        return super().act(turn, rec)
