"""Progress labels and oracle critics, from the simulator and the expert (ours, not in the paper).

`progress_label` scores a candidate by the steps it costs on the way to the goal against the expert's action,
both simulated from the same state with `expert_plan_from` planning the rest. `OracleCritics` computes it online,
with the simulator's verdict as C_F, for the `ddcg_oracle` upper bound and its split per critic (`ddcg_oracle_cf`,
`ddcg_oracle_cq`).
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.env.actions import Action
from pipeline.env.environment import VirtualHomeEnv
from pipeline.env.parser import ActionParseError, parse_action
from pipeline.tasks.episode import Episode
from pipeline.tasks.expert import ExpertError
from pipeline.critics.expert_cache import PLANS
from pipeline.stop import DONE
from pipeline.text import candidate_text

EXPERT_SCORE = 10.0
BAND_TOP, BAND_FLOOR = 9.0, 3.0  # the suboptimal band, as for the similarity labels
STEP_PENALTY = 3.0  # label points per extra step: 9 (none), 6 (one), 3 (two or more)


def steps_to_goal(episode: Episode, env: VirtualHomeEnv, action: Action | None) -> float:
    """Steps to the goal when `action` is taken from the state `env` is in and the expert plans the rest:
    1 + the length of `expert_plan_from` the next state. The stop (None) costs 0 where the goal holds.
    inf: a stop where it does not, an action the simulator refuses, a state the expert cannot plan from.
    `env` is left in the state it was in."""
    start = env.state
    if action is None:
        return 0.0 if episode.goal.holds(start) else math.inf
    try:
        if not env.step(action).executed:
            return math.inf
        return 1.0 + len(PLANS.plan_from(episode, env))
    except ExpertError:
        return math.inf
    finally:
        env.restore(start)


def progress_from_extra_steps(extra: float) -> float:
    """The suboptimal band from d = extra steps to the goal against the expert's action:
    label = max(3, 9 - 3 * max(d, 0)). d <= 0 (as short as the expert's, or shorter: the expert is greedy) gives 9;
    d = 1 (a detour: one wasted step) gives 6; d >= 2 (an undo: progress lost), or never reaching the goal, 3."""
    if not math.isfinite(extra):
        return BAND_FLOOR
    return max(BAND_FLOOR, BAND_TOP - STEP_PENALTY * max(extra, 0.0))


def progress_label(
    episode: Episode, env: VirtualHomeEnv, candidate: Action | None, expert: Action | None, expert_steps=None
) -> float:
    """C_Q's progress label of a feasible candidate at the state `env` is in (None: the stop signal): 10 when it is
    the expert's action, else `progress_from_extra_steps(steps_to_goal(candidate) - steps_to_goal(expert))`.
    `expert_steps`: that state's steps_to_goal(expert), when already known. `env` is left in its state."""
    if candidate == expert:
        return EXPERT_SCORE
    if expert_steps is None:
        expert_steps = steps_to_goal(episode, env, expert)
    return progress_from_extra_steps(steps_to_goal(episode, env, candidate) - expert_steps)


def expert_action_or_none(episode: Episode, env: VirtualHomeEnv) -> Action | None:
    """The expert's next action from the state `env` is in (None: the goal holds, or the expert cannot plan)."""
    try:
        plan = PLANS.plan_from(episode, env)
    except ExpertError:
        return None
    return parse_action(plan[0]) if plan else None


_UNPARSABLE = object()


class OracleCritics:
    """C_F and C_Q in one, for `DDCGAgent`'s scorer interface (`p_feasible(texts)`, `score(texts)`): C_F is 1 when
    the simulator executes the candidate from the current state and 0 otherwise; C_Q is its `progress_label`.
    The agent calls `reset(episode)` at the start of an episode and `see(state)` each turn, with the turn's
    snapshot state; the candidate comes back out of each critic input text (`candidate_text`)."""

    def __init__(self):
        self.env = VirtualHomeEnv()
        self.episode: Episode | None = None
        self._state = None
        self._expert: Action | None = None
        self._expert_steps: float | None = None

    def reset(self, episode: Episode) -> None:
        self.episode = episode
        episode.make_env(self.env)
        self._state = None

    def see(self, state) -> None:
        if state is not self._state:
            self._state = state
            self.env.restore(state)
            self._expert, self._expert_steps = None, None

    def _require(self):
        if self.episode is None or self._state is None:
            raise RuntimeError("OracleCritics: call reset(episode) and see(state) before scoring")

    @staticmethod
    def _candidate(text: str):
        t = candidate_text(text).strip()
        if t == DONE:
            return None
        try:
            return parse_action(t)
        except ActionParseError:
            return _UNPARSABLE

    def p_feasible(self, texts: list[str]) -> np.ndarray:
        self._require()
        out = []
        for text in texts:
            a = self._candidate(text)
            out.append(1.0 if a is None or (a is not _UNPARSABLE and self.env.is_feasible(a)) else 0.0)
        return np.array(out, dtype=float)

    def score(self, texts: list[str]) -> np.ndarray:
        self._require()
        if self._expert_steps is None:
            self._expert = expert_action_or_none(self.episode, self.env)
            self._expert_steps = steps_to_goal(self.episode, self.env, self._expert)
        out = []
        for text in texts:
            a = self._candidate(text)
            if a is _UNPARSABLE or (a is not None and not self.env.is_feasible(a)):
                out.append(0.0)  # an infeasible row's label is below the band
                continue
            out.append(progress_label(self.episode, self.env, a, self._expert, self._expert_steps))
        return np.array(out, dtype=float)
