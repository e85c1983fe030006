"""One episode: the one place where an agent and the environment meet.

The episode goes on until the goal holds or `max_steps` turns have cost a step (base.EPISODE_END); only an
open-loop agent stops it earlier, at the end of its program.
A turn costs a step when it sends an action (a failed action leaves the state unchanged), when the
planner raised, hung past its timeout or returned garbage (recorded with the reason), and when a
critic-guided agent found nothing it may send (an idle step). The agent's final stop turn is
recorded but costs nothing. Nothing an agent or planner does ends the run with an exception.
"""

from __future__ import annotations

import random
import sys
import time
from collections import Counter

import numpy as np

from pipeline.agents.base import Agent, Decision, PlannerFailure, Snapshot, Turn
from pipeline.env.actions import Action
from pipeline.env.environment import StepResult, VirtualHomeEnv
from pipeline.env.parser import ActionParseError, parse_action
from pipeline.planners.base import PlannerError
from pipeline.records import EpisodeRecord, StepRecord, candidates_considered
from pipeline.text import short_action


def seed_everything(seed: int) -> np.random.Generator:
    """Seed the global generators a planner might use, and return the episode's own generator."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch = sys.modules.get("torch")  # only if a planner already imported it
    if torch is not None:
        torch.manual_seed(seed)
    return np.random.default_rng(seed)


def executed_as(action: Action | str) -> str | None:
    """History item for an executed action (raw text that the simulator's parser accepted, too)."""
    if isinstance(action, Action):
        return short_action(action)
    try:
        return short_action(parse_action(action))
    except ActionParseError:
        return None


def rollout(episode, agent: Agent, max_steps: int, seed: int, *, env: VirtualHomeEnv | None = None) -> EpisodeRecord:
    """Run `agent` on `episode` (pipeline.tasks.episode.Episode) and return its record.

    `env` may be given to share an environment object with test critics; it is reset here."""
    t_start = time.perf_counter()
    rng = seed_everything(seed)
    env, obs = episode.make_env(env)
    rec = EpisodeRecord(
        episode.episode_id, getattr(agent, "method", type(agent).__name__), episode.split, seed, max_steps
    )
    history: list[str] = []
    failures: Counter = Counter()
    last: StepResult | None = None
    agent.reset(episode, rng)

    turn_index = 0
    while True:
        if episode.goal.holds(env.state):
            rec.stop_reason = "goal"
            break
        if rec.steps >= max_steps:
            rec.stop_reason = "step_limit"
            break
        t0 = time.perf_counter()
        srec = StepRecord(step=turn_index)
        turn = Turn(rec.steps, max_steps, obs, tuple(history), last, Snapshot(env.state, tuple(history)))
        try:
            decision = agent.act(turn, srec)
            if not isinstance(decision, Decision):
                raise TypeError(f"act() returned {type(decision).__name__}, not a Decision")
        except PlannerFailure as e:
            decision = None
            srec.outcome, srec.reason = "planner_error", str(e)
            rec.planner_errors += 1
        except PlannerError:  # unreachable endpoint, unknown model, replay-only miss: not a lost step
            raise
        except Exception as e:  # a bug in an agent or critic: record it, lose the step, keep going
            decision = None
            srec.outcome, srec.reason = "agent_error", f"{type(e).__name__}: {str(e)[:300]}"
            rec.agent_errors += 1

        if decision is not None:
            srec.reason = srec.reason or decision.reason
            if decision.restore is not None:
                env.restore(decision.restore.state)
                history = list(decision.restore.history)
                srec.restored = True
            if decision.stop is not None and decision.action is None:
                srec.outcome, srec.counts_as_step = "stop", False
                rec.stop_reason = decision.stop
            elif decision.action is not None:
                result = env.step(decision.action)
                srec.action = result.action
                srec.executed, srec.error_type, srec.message = result.executed, result.error_type, result.message
                srec.missing_preconditions = [str(p) for p in result.missing_preconditions]
                rec.n_sent += 1
                if result.executed:
                    rec.n_executed += 1
                    srec.outcome = "executed"
                    item = executed_as(decision.action)
                    if item is not None:
                        history.append(item)
                else:
                    srec.outcome = "failed"
                    failures[result.error_type or "unknown"] += 1
                last = result
            else:
                srec.outcome = "idle"

        srec.candidates_considered = candidates_considered(srec)
        srec.wall_seconds = time.perf_counter() - t0
        rec.step_records.append(srec)
        turn_index += 1
        if srec.counts_as_step:
            rec.steps += 1
        if srec.outcome == "stop":
            break
        obs = env.observe()

    for s in rec.step_records:
        rec.planner_calls += s.planner_calls
        rec.tokens_in += s.tokens_in
        rec.tokens_out += s.tokens_out
        rec.planner_seconds += s.planner_seconds
        rec.critic_calls += s.critic_calls
        rec.critic_texts += s.critic_texts
        rec.critic_seconds += s.critic_seconds
        rec.rejected_cf += sum(p.verdict == "infeasible" for p in s.proposals)
        rec.rejected_cq += sum(p.verdict in ("low_quality", "low_score") for p in s.proposals)
        rec.fallbacks += s.fallback is not None
        rec.candidates_considered += s.candidates_considered
        rec.stops_dropped += s.stops_dropped
    rec.success = episode.goal.holds(env.state)
    rec.goal_progress = [min(p.progress(env.state), p.count) for p in episode.goal.predicates]
    rec.goal_counts = [p.count for p in episode.goal.predicates]
    rec.any_failure = rec.n_executed < rec.n_sent
    rec.failures_by_error_type = dict(sorted(failures.items()))
    rec.wall_seconds = time.perf_counter() - t_start
    return rec
