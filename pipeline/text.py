"""The one text rendering of (goal, observation, history[, candidate]) that the local planner
and the critics read. Its version is stored with every checkpoint trained on it, so a model
refuses inputs rendered differently (see `check_rendering`)."""
from __future__ import annotations

from collections.abc import Sequence

from pipeline.env.actions import Action
from pipeline.env.observation import Observation

RENDERING_VERSION = "ddcg-text-v4"  # v4: goal targets named with their ids
HISTORY_SHOWN = 4  # recent executed actions kept in the text


class RenderingMismatch(ValueError):
    pass


def check_rendering(found: str | None, where: str) -> None:
    if found != RENDERING_VERSION:
        raise RenderingMismatch(f"{where} was trained on text rendering {found!r}, this code renders {RENDERING_VERSION!r}")


def _relevant(obs: Observation, goal_classes: set[str], action: Action | None) -> list:
    """Objects worth naming: goal objects and targets, what the action touches, containers and appliances."""
    ids = set(action.ids) if action is not None else set()
    keep = []
    for o in obs.objects:
        if o.id in ids or o.class_name in goal_classes or o.states:
            keep.append(o)
    return keep


def render_state(goal_text: str, obs: Observation, history: Sequence[str], goal_classes: set[str] | None = None,
                 action: Action | None = None) -> str:
    names = obs.known()
    parts = [f"goal: {goal_text}", "rooms: " + " ".join(f"{n}({i})" for n, i in obs.rooms),
             f"room: {obs.room[0]}({obs.room[1]})",
             "holding: " + (" ".join(f"{n}({i})" for n, i in obs.holding) or "nothing")]
    objs = []
    for o in _relevant(obs, goal_classes or set(), action):
        tags = [s.lower() for s in o.states] + [f"in {names.get(c, '?')}({c})" for c in o.inside]
        tags += [f"on {names.get(s, '?')}({s})" for s in o.on] + (["near"] if o.id in obs.close else [])
        objs.append(f"{o.class_name}({o.id})" + (f"[{','.join(tags)}]" if tags else ""))
    parts.append("see: " + " ".join(objs))
    # not "done:": that is the local planner's stop word, and the policy confused the two
    parts.append("history: " + (" ; ".join(history[-HISTORY_SHOWN:]) or "none"))
    return " | ".join(parts)


def short_action(action: Action) -> str:
    """Compact action text used in histories and as the planner's target: `putin plate(1001) dishwasher(150)`."""
    return " ".join([action.verb.lower()] + [f"{n}({i})" for n, i in action.args])


def render_critic_input(goal_text: str, obs: Observation, history: Sequence[str], action_text: str,
                        goal_classes: set[str] | None = None, action: Action | None = None) -> str:
    """Critic input: the state text, then the candidate (raw text if it did not parse)."""
    return render_state(goal_text, obs, history, goal_classes, action) + " || action: " + action_text
