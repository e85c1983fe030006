"""Walk an episode's expert plan in the simulator, yielding every (state, expert action) on it."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from pipeline.env.actions import Action
from pipeline.env.environment import VirtualHomeEnv
from pipeline.env.observation import Observation
from pipeline.env.parser import parse_action
from pipeline.tasks.episode import Episode
from pipeline.text import short_action


@dataclass
class ExpertStep:
    episode: Episode
    t: int
    env: VirtualHomeEnv  # positioned at the state before `action` (valid until the next iteration)
    observation: Observation
    history: list[str]
    action: Action | None  # None at the final state, where the goal holds


def expert_steps(
    episode: Episode, env: VirtualHomeEnv | None = None, include_final: bool = True
) -> Iterator[ExpertStep]:
    env, obs = episode.make_env(env)
    history: list[str] = []
    for t, line in enumerate(episode.expert_plan):
        action = parse_action(line)
        yield ExpertStep(episode, t, env, obs, list(history), action)
        result = env.step(action)
        if not result.executed:
            raise RuntimeError(f"episode {episode.episode_id}: expert step {t} {line!r} failed: {result.message}")
        history.append(short_action(action))
        obs = env.observe()
    if include_final:
        yield ExpertStep(episode, len(episode.expert_plan), env, obs, list(history), None)
