"""Per-episode records: their types (what rollout and the agents fill in) and their files on disk, the one
format that evaluation writes and reports read.

A records dir holds `<root>/<method>/<split>.jsonl`: one JSON object per finished episode (keys sorted),
appended as episodes finish, so a line cut off by a kill is possible and is dropped on read.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

# proposal verdicts of candidates an agent never looked at: not among the step's `candidates_considered`
NOT_CONSIDERED = frozenset({"unused", "over_budget", "random_walk"})
TIME_FIELDS = ("wall_seconds", "planner_seconds", "critic_seconds")  # the only fields two same-seed runs may differ in


# ---------------------------------------------------------------------------------------------
# The records (plain dataclasses: dataclasses.asdict gives JSON-serialisable dicts)
# ---------------------------------------------------------------------------------------------
@dataclass
class ProposalRecord:
    attempt: int  # which planner call of this step produced it (0 = first)
    text: str  # what the planner said (truncated: pipeline.agents.base.MAX_TEXT)
    action: str | None  # parsed action, script form; None when it did not parse
    logprob: float | None  # log pi_llm(a|s) as the planner gave it (None when not finite)
    error: str | None = None  # the planner's parse/backend error for this candidate
    p_feasible: float | None = None  # C_F's P(feasible), when asked
    quality: float | None = None  # C_Q's score (DGAP: its single regressor's score), when asked
    # chosen | infeasible | low_quality | low_score | not_chosen | repeat | failed_before | duplicate | stop
    # | sent_unparsed | unused | over_budget | program | sampled | decider | random_walk
    verdict: str = ""


@dataclass
class StepRecord:
    step: int  # index of this turn in the episode
    goal_text: str = ""  # the goal text the planner was given (MLDT: the current sub-goal)
    proposals: list[ProposalRecord] = field(default_factory=list)
    feedback: list[str] = field(default_factory=list)  # every feedback string given to the planner this turn, in order
    action: str | None = (
        None  # what was sent to the simulator (script form, or the raw unparsed text); None: nothing sent
    )
    executed: bool = False
    error_type: str | None = None
    message: str = ""
    missing_preconditions: list[str] = field(default_factory=list)
    outcome: str = ""  # executed | failed | idle | stop | planner_error | agent_error
    reason: str = ""  # why: planner error text, fallback description, assertion recovery, backtracking
    fallback: str | None = None  # what was done when no candidate passed (best_rejected / none_feasible / random_walk)
    restored: bool = False  # the agent had the simulator state restored to an earlier snapshot first (Tree-Planner)
    counts_as_step: bool = True  # False only for the final stop turn
    candidates_considered: int = 0  # distinct candidates the method looked at (candidates_considered())
    stops_dropped: int = 0  # stop answers a closed-loop agent dropped (EPISODE_END)
    planner_calls: int = 0
    tokens_in: int = 0
    tokens_out: int = 0
    planner_seconds: float = 0.0
    critic_calls: int = 0  # critic invocations (each scores a batch)
    critic_texts: int = 0  # texts scored
    critic_seconds: float = 0.0
    wall_seconds: float = 0.0


@dataclass
class EpisodeRecord:
    episode_id: str
    method: str
    split: str
    seed: int
    max_steps: int
    success: bool = False  # the goal holds at the end
    steps: int = 0  # turns that cost a step (actions sent + planner errors + idle steps)
    n_sent: int = 0  # actions sent to the simulator (denominator of step-level Exec)
    n_executed: int = 0
    any_failure: bool = False  # some sent action failed (episode-level Exec counts episodes without one)
    stop_reason: str = ""  # goal | step_limit; open loop also plan_end | tree_exhausted | planner_stop
    failures_by_error_type: dict[str, int] = field(default_factory=dict)
    planner_calls: int = 0
    tokens_in: int = 0
    tokens_out: int = 0
    planner_errors: int = 0  # turns lost to a planner that raised, hung or returned garbage
    agent_errors: int = 0  # turns lost to a bug in an agent or critic (should stay 0)
    critic_calls: int = 0
    critic_texts: int = 0
    rejected_cf: int = 0  # proposals C_F rejected
    rejected_cq: int = 0  # proposals C_Q (or DGAP's regressor) rejected
    fallbacks: int = 0
    candidates_considered: int = 0  # summed over the steps
    stops_dropped: int = 0
    goal_progress: list[int] = field(default_factory=list)  # per predicate, at the end
    goal_counts: list[int] = field(default_factory=list)  # per predicate, how many it asks for
    planner_seconds: float = 0.0
    critic_seconds: float = 0.0
    wall_seconds: float = 0.0
    step_records: list[StepRecord] = field(default_factory=list)

    @property
    def exec_rate(self) -> float | None:
        return self.n_executed / self.n_sent if self.n_sent else None

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "EpisodeRecord":
        def known(cls, x: dict) -> dict:  # tolerate fields added by later versions
            names = {f.name for f in fields(cls)}
            return {k: v for k, v in x.items() if k in names}

        d = known(EpisodeRecord, d)
        steps = []
        for s in d.get("step_records", []):
            s = known(StepRecord, s)
            s["proposals"] = [ProposalRecord(**known(ProposalRecord, p)) for p in s.get("proposals", [])]
            steps.append(StepRecord(**s))
        d["step_records"] = steps
        return EpisodeRecord(**d)

    def comparable(self) -> dict:
        """The record without its timing fields: equal for two runs with the same seed."""

        def strip(x):
            if isinstance(x, dict):
                return {k: strip(v) for k, v in x.items() if k not in TIME_FIELDS}
            if isinstance(x, list):
                return [strip(v) for v in x]
            return x

        return strip(self.to_dict())


def candidates_considered(step: StepRecord) -> int:
    """The distinct candidates (by action, else by text) a step's agent looked at: every proposal but those it
    never looked at (NOT_CONSIDERED); a repeat or duplicate of one is the same candidate."""
    return len({p.action or "text:" + p.text.strip() for p in step.proposals if p.verdict not in NOT_CONSIDERED})


# ---------------------------------------------------------------------------------------------
# Records files
# ---------------------------------------------------------------------------------------------
def records_path(root: str | Path, method: str, split: str) -> Path:
    return Path(root) / method / f"{split}.jsonl"


def read_records(path: str | Path) -> list[dict]:
    """Finished records; a line cut off by a kill is dropped (and redone)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def append_records(path: str | Path, recs: list[dict]) -> None:
    with open(path, "a") as f:
        for r in recs:
            f.write(json.dumps(r, sort_keys=True) + "\n")


def write_records(path: str | Path, recs: list[dict]) -> None:
    """Replace the file atomically, so a kill leaves the old file or the new one, never half of it."""
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in recs))
    os.replace(tmp, path)


def read_records_dir(root: str | Path) -> dict[tuple[str, str], list[dict]]:
    """(method, split) -> records, for every records file under `root`."""
    return {(p.parent.name, p.stem): read_records(p) for p in sorted(Path(root).glob("*/*.jsonl"))}


def summarize(records: list[dict]) -> dict:
    """SR, both Exec definitions, and the per-episode costs of one method on one split."""
    n = len(records)
    if n == 0:
        return {"episodes": 0}
    sent = sum(r["n_sent"] for r in records)
    failures: Counter = Counter()
    for r in records:
        failures.update(r.get("failures_by_error_type", {}))
    mean = lambda k: sum(r.get(k, 0) for r in records) / n  # noqa: E731
    asked = sum(sum(r.get("goal_counts", [])) for r in records)
    steps = sum(r.get("steps", 0) for r in records)
    per_step = lambda k: sum(r.get(k, 0) for r in records) / steps if steps else None  # noqa: E731
    return {
        "episodes": n,
        "sr": 100.0 * sum(bool(r["success"]) for r in records) / n,
        "exec_step": 100.0 * sum(r["n_executed"] for r in records) / sent if sent else None,
        "exec_episode": 100.0 * sum(not r["any_failure"] for r in records) / n,
        # goal-condition recall: share of the goals' object placements/states reached (partial credit; SR's tie-break)
        "goal_progress": 100.0 * sum(sum(r.get("goal_progress", [])) for r in records) / asked if asked else None,
        "mean_steps": mean("steps"),
        "actions_sent": mean("n_sent"),
        "planner_calls": mean("planner_calls"),
        "tokens": mean("tokens_in") + mean("tokens_out"),
        "critic_calls": mean("critic_calls"),
        "rejected_cf": mean("rejected_cf"),
        "rejected_cq": mean("rejected_cq"),
        "fallbacks": mean("fallbacks"),
        "candidates_per_step": per_step("candidates_considered"),
        "planner_calls_per_step": per_step("planner_calls"),
        "critic_texts_per_step": per_step("critic_texts"),
        "stops_dropped": mean("stops_dropped"),
        "planner_errors": mean("planner_errors"),
        "agent_errors": mean("agent_errors"),
        "wall_seconds": mean("wall_seconds"),
        "failures_by_error_type": dict(sorted(failures.items())),
    }
