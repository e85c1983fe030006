"""What every agent shares: the Agent protocol, the proposals' records (the record types are in
pipeline.records), and a guarded way to call the planner and the critics.

An agent never touches the environment. `rollout` hands it a `Turn` (fresh observation, executed
history, the last simulator result, an opaque snapshot of the current state) and gets back a
`Decision`: an action to send, a stop (only open-loop methods, at the end of their program or tree), or
nothing (an idle step), optionally with a snapshot to restore first (Tree-Planner's backtracking). The
agent fills the turn's `StepRecord` with what it proposed, what the critics said and what feedback it gave
the planner; rollout fills in what the simulator did.

Planner calls go through `AgentBase.propose` / `propose_plan`: a call that raises, runs past
`timeout_s`, or returns something that is not a list of candidates raises `PlannerFailure`, which
costs the step (rollout records it with its reason) and never the run. `propose` never returns a stop
to a closed-loop agent (EPISODE_END).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from pipeline.env.actions import Action
from pipeline.env.environment import StepResult
from pipeline.env.observation import Observation
from pipeline.env.parser import ActionParseError, parse_action
from pipeline.planners.base import Candidate, Planner, PlannerContext, PlannerError
from pipeline.records import ProposalRecord, StepRecord
from pipeline.stop import DONE, is_stop_text
from pipeline.text import render_critic_input, short_action

NOT_DONE = "not done: the task is not complete yet; give the next action"  # the feedback after a dropped stop
MAX_TEXT = 300  # characters of planner text kept per proposal in the records


def is_stop(c: Candidate) -> bool:
    """A candidate that did not parse as an action and whose text is the stop signal (pipeline.stop)."""
    return c.action is None and is_stop_text(c.text)


def _finite(x: Any, default: float | None = None) -> float | None:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def proposal_record(c: Candidate, attempt: int) -> ProposalRecord:
    """A planner candidate as the records keep it (text cut to MAX_TEXT, a non-finite logprob as None)."""
    text = c.text if isinstance(c.text, str) else repr(c.text)
    return ProposalRecord(
        attempt,
        text[:MAX_TEXT],
        c.action.script() if c.action is not None else None,
        _finite(c.logprob),
        None if c.error is None else str(c.error)[:MAX_TEXT],
    )


def record_proposals(rec: StepRecord, cands: list[Candidate], attempt: int = 0) -> list[ProposalRecord]:
    """Append the candidates to the step's proposals; returns their records (for their verdicts)."""
    precs = [proposal_record(c, attempt) for c in cands]
    rec.proposals.extend(precs)
    return precs


def candidate_key(c: Candidate) -> str:
    """Which candidates are the same: the grounded action, else the text."""
    return c.action.script() if c.action is not None else "text:" + c.text.strip()


# ---------------------------------------------------------------------------------------------
# What rollout and an agent exchange
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Snapshot:
    """An opaque handle on a past simulator state and the executed history at that point."""

    state: Any
    history: tuple[str, ...]


@dataclass(frozen=True)
class Turn:
    step: int
    max_steps: int
    observation: Observation
    history: tuple[str, ...]  # executed actions so far, short form
    last_result: StepResult | None  # the simulator's answer to the previous action sent (None at the start)
    snapshot: Snapshot  # the current state, for agents that backtrack

    @property
    def steps_left(self) -> int:
        return self.max_steps - self.step


@dataclass
class Decision:
    action: Action | str | None = None  # what to send; raw planner text when it did not parse (fails in the parser)
    stop: str | None = None  # stop reason; the episode ends without sending anything
    restore: Snapshot | None = None  # restore this state (and history) before sending `action`
    reason: str = ""


class FailureMemory:
    """What the simulator refused since the last action that executed (a failed action leaves the state unchanged,
    so it would fail again): the refused actions' keys, and one "failed: <action>: <message>" line for each."""

    def __init__(self):
        self.keys: set[str] = set()
        self.notes: list[str] = []

    def update(self, key: str, text: str, result: StepResult) -> None:
        """Record the answer to the action sent last (`key` identifies it, `text` names it in the feedback)."""
        if result.executed:
            self.keys, self.notes = set(), []
            return
        self.keys.add(key)
        note = f"failed: {text}: {result.message or result.error_type}"
        if note not in self.notes:
            self.notes.append(note)


class PlannerFailure(RuntimeError):
    """The planner could not give a usable answer this turn (raised, timed out, garbage reply)."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


class Agent(Protocol):
    method: str

    def reset(self, episode, rng: np.random.Generator) -> None:
        """Start an episode (episode: pipeline.tasks.episode.Episode); rng is the episode's seeded generator."""
        ...

    def act(self, turn: Turn, record: StepRecord) -> Decision:
        """Decide this turn, writing proposals, verdicts and feedback into `record`."""
        ...


def call_with_timeout(fn, timeout_s: float | None):
    """fn() in a daemon thread, abandoned (PlannerFailure 'timeout') when it runs past timeout_s."""
    if timeout_s is None:
        return fn()
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = e

    t = threading.Thread(target=run, daemon=True, name="planner-call")
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise PlannerFailure("timeout", f"the planner did not answer within {timeout_s:g}s")
    if "error" in box:
        raise box["error"]
    return box["value"]


class AgentBase:
    """Shared plumbing: the episode, guarded planner calls, critic calls, critic input text."""

    method = "base"

    def __init__(self, planner: Planner, *, timeout_s: float | None = None):
        self.planner = planner
        self.timeout_s = timeout_s
        self.episode = None
        self.rng: np.random.Generator = np.random.default_rng(0)

    def reset(self, episode, rng: np.random.Generator) -> None:
        self.episode = episode
        self.rng = rng

    # -- contexts ---------------------------------------------------------------------------
    def context(
        self,
        turn: Turn,
        feedback=(),
        *,
        goal=None,
        goal_text: str | None = None,
        goal_classes: set[str] | None = None,
        history=None,
        observation: Observation | None = None,
        allow_stop: bool = False,
    ) -> PlannerContext:
        """The planner's context for this turn; `allow_stop` only for an open-loop plan (EPISODE_END)."""
        ep = self.episode
        return PlannerContext(
            goal=goal if goal is not None else ep.goal,
            goal_text=goal_text if goal_text is not None else ep.goal_text,
            observation=observation if observation is not None else turn.observation,
            history=list(turn.history if history is None else history),
            feedback=list(feedback),
            goal_classes=set(goal_classes if goal_classes is not None else ep.goal_classes()),
            allow_stop=allow_stop,
        )

    # -- the planner, guarded ---------------------------------------------------------------
    def _call(self, fn, ctx: PlannerContext, rec: StepRecord, what: str) -> list[Candidate]:
        usage = getattr(self.planner, "usage", None)
        before = (getattr(usage, "tokens_in", 0), getattr(usage, "tokens_out", 0))
        rec.planner_calls += 1
        for fb in ctx.feedback:
            if fb not in rec.feedback:
                rec.feedback.append(fb)
        if not rec.goal_text:
            rec.goal_text = ctx.goal_text
        t0 = time.perf_counter()
        try:
            reply = call_with_timeout(fn, self.timeout_s)
        except (PlannerFailure, PlannerError):  # PlannerError: a misconfigured backend stops the run, loudly
            raise
        except Exception as e:  # a backend that raises costs the step, never the run
            raise PlannerFailure("exception", f"{what} raised {type(e).__name__}: {str(e)[:200]}") from None
        finally:
            rec.planner_seconds += time.perf_counter() - t0
            if usage is not None:
                rec.tokens_in += max(0, int(getattr(usage, "tokens_in", 0) - before[0]))
                rec.tokens_out += max(0, int(getattr(usage, "tokens_out", 0) - before[1]))
        return self._validate(reply, ctx, what)

    def _validate(self, reply, ctx: PlannerContext, what: str) -> list[Candidate]:
        if not isinstance(reply, (list, tuple)):
            raise PlannerFailure("garbage", f"{what} returned {type(reply).__name__}, not a list of candidates")
        out = []
        for c in reply:
            if isinstance(c, str):  # a bare string: parse it ourselves
                c = Candidate(c, None)
            if not isinstance(c, Candidate) and not (hasattr(c, "text") and hasattr(c, "action")):
                raise PlannerFailure("garbage", f"{what} returned a {type(c).__name__} among its candidates")
            text = c.text if isinstance(c.text, str) else ("" if c.text is None else repr(c.text))
            action = c.action if isinstance(c.action, Action) else None
            error = getattr(c, "error", None)
            if action is None and text and error is None and not is_stop(Candidate(text, None)):
                try:
                    action = parse_action(text, ctx.observation.known())
                except ActionParseError as e:
                    error = str(e)
            out.append(Candidate(text, action, _finite(getattr(c, "logprob", 0.0), -1e9), error))
        usable = [c for c in out if c.action is not None or c.text.strip()]
        if not usable:
            errors = "; ".join(sorted({str(c.error) for c in out if c.error})) or "no candidates"
            raise PlannerFailure("no_answer", f"{what} gave no usable candidate ({errors[:200]})")
        return usable

    def propose(self, ctx: PlannerContext, n: int, rec: StepRecord) -> list[Candidate]:
        """Up to n candidates. Where the stop is not offered (`ctx.allow_stop` False) a stop answer is dropped,
        and a reply of nothing else is asked again once with the NOT_DONE feedback (a planner whose decoding
        honours `allow_stop`, like the local policy, never needs it)."""
        cands = self._call(lambda: self.planner.propose(ctx, n), ctx, rec, "propose")
        if ctx.allow_stop:
            return cands
        actions = self._drop_stops(cands, rec)
        if not actions:
            again = replace(ctx, feedback=[*ctx.feedback, NOT_DONE])
            actions = self._drop_stops(self._call(lambda: self.planner.propose(again, n), again, rec, "propose"), rec)
        if not actions:
            raise PlannerFailure("only_stop", "the planner answered only that the task is done, twice")
        return actions

    @staticmethod
    def _drop_stops(cands: list[Candidate], rec: StepRecord) -> list[Candidate]:
        kept = [c for c in cands if not is_stop(c)]
        rec.stops_dropped += len(cands) - len(kept)
        return kept

    def propose_plan(self, ctx: PlannerContext, max_steps: int, rec: StepRecord) -> list[Candidate]:
        return self._call(lambda: self.planner.propose_plan(ctx, max_steps), ctx, rec, "propose_plan")

    # -- critics ----------------------------------------------------------------------------
    @staticmethod
    def action_text(c: Candidate) -> str:
        """The candidate as the critics and the feedback name it: the short form, the stop word, or the raw text."""
        if is_stop(c):
            return DONE
        return short_action(c.action) if c.action is not None else c.text

    def critic_input(self, ctx: PlannerContext, c: Candidate) -> str:
        return render_critic_input(
            ctx.goal_text, ctx.observation, ctx.history, self.action_text(c), ctx.goal_classes, c.action
        )

    @staticmethod
    def _scores(fn, texts: list[str], rec: StepRecord, lo: float, hi: float, what: str) -> np.ndarray:
        if not texts:
            return np.zeros(0)
        t0 = time.perf_counter()
        out = np.asarray(fn(texts), dtype=float).reshape(-1)
        rec.critic_seconds += time.perf_counter() - t0
        rec.critic_calls += 1
        rec.critic_texts += len(texts)
        if out.shape[0] != len(texts):
            raise ValueError(f"{what} returned {out.shape[0]} scores for {len(texts)} texts")
        return np.clip(np.nan_to_num(out, nan=lo, posinf=hi, neginf=lo), lo, hi)

    def p_feasible(self, critic, texts: list[str], rec: StepRecord) -> np.ndarray:
        return self._scores(critic.p_feasible, texts, rec, 0.0, 1.0, "the feasibility critic")

    def quality(self, critic, texts: list[str], rec: StepRecord) -> np.ndarray:
        return self._scores(critic.score, texts, rec, 0.0, 10.0, "the quality critic")

    # -- the protocol -------------------------------------------------------------------------
    def act(self, turn: Turn, record: StepRecord) -> Decision:  # pragma: no cover - abstract
        raise NotImplementedError


EPISODE_END = (
    "An episode ends when the goal holds or at the step limit, the same for every method and ablation; nothing "
    "else ends it. A closed-loop method is never offered the planner's stop (the local policy's decoding masks "
    "it; a chat model's stop answer is dropped and asked again): success is checked after every step, so an "
    "online stop can only be premature, and LID, whose protocol this is, has no stop. The open-loop methods "
    "(ProgPrompt, Tree-Planner) end where their program or action tree ends, as their papers define them."
)


def send_top(c: Candidate) -> Action | str:
    """What an agent without a critic sends for a candidate: the action, or the raw text (the
    simulator's parser then rejects it: an infeasible step, as BENCHMARK.md requires)."""
    return c.action if c.action is not None else c.text
