"""DDCG with oracle critics (ours, upper bounds): the same planner, loop and fallback, with C_F the simulator's
verdict and/or C_Q the progress label (pipeline.critics.oracle.OracleCritics), read from the turn's full state
(hidden objects included, which the learned critics' text does not show).

Three rows of Table 3 split the oracle's gain per critic: `ddcg_oracle` (both oracles), `ddcg_oracle_cf`
(oracle C_F, learned C_Q) and `ddcg_oracle_cq` (learned C_F, oracle C_Q)."""

from __future__ import annotations

from pipeline.agents.ddcg import DDCGAgent
from pipeline.critics.oracle import OracleCritics, progress_from_extra_steps

# The oracle C_Q's own threshold: a candidate passes when it reaches the goal in no more steps than the expert's
# action (label 9, or 10 for the expert's own). The tuned tau is a percentile of the learned C_Q's scores, another
# scale: below 6, it let the oracle pass detours (docs/deviations.md, "Oracle critics").
ORACLE_TAU = progress_from_extra_steps(0.0)

# method -> (C_F is the oracle, C_Q is the oracle)
ORACLE_METHODS = {"ddcg_oracle": (True, True), "ddcg_oracle_cf": (True, False), "ddcg_oracle_cq": (False, True)}


class OracleDDCGAgent(DDCGAgent):
    """`DDCGAgent` with the oracle in place of C_F, of C_Q or of both (`method`, one of ORACLE_METHODS); the
    learned critic of the other role is `cf` or `cq`. The oracle is given the episode at `reset` and each
    turn's snapshot state before the turn is judged. An oracle C_Q judges at ORACLE_TAU, not at the `tau` given
    (the learned C_Q's), which a learned C_Q keeps."""

    def __init__(
        self, planner, method: str = "ddcg_oracle", cf=None, cq=None, oracle: OracleCritics | None = None, **kw
    ):
        if method not in ORACLE_METHODS:
            raise ValueError(f"unknown oracle method {method!r}; known: {', '.join(ORACLE_METHODS)}")
        oracle_cf, oracle_cq = ORACLE_METHODS[method]
        learned = {"C_F": (cf, oracle_cf), "C_Q": (cq, oracle_cq)}
        for role, (critic, is_oracle) in learned.items():
            if (critic is None) != is_oracle:
                raise ValueError(
                    f"{method}: {role} is {'the oracle' if is_oracle else 'learned'}; "
                    f"{'no' if is_oracle else 'a'} learned {role} must be given"
                )
        oracle = oracle or OracleCritics()
        if oracle_cq:
            kw["tau"] = ORACLE_TAU
        super().__init__(
            planner, oracle if oracle_cf else cf, oracle if oracle_cq else cq, use_cf=True, use_cq=True, **kw
        )
        self.oracle = oracle
        self.method = method

    def reset(self, episode, rng):
        super().reset(episode, rng)
        self.oracle.reset(episode)

    def act(self, turn, rec):
        self.oracle.see(turn.snapshot.state)
        return super().act(turn, rec)
