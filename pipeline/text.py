"""The one text rendering of (goal, observation, history[, candidate]) that the local planner
and the critics read. Its version is stored with every checkpoint trained on it, so a model
refuses inputs rendered differently (see `check_rendering`)."""

from __future__ import annotations

from collections.abc import Sequence

from pipeline.env.actions import NEEDED_PROPERTY, PUT_VERBS, Action
from pipeline.env.observation import Observation
from pipeline.env.parser import ActionParseError, parse_action

# v5: the planner's state text carries the critics' facts too: near = the simulator's reach, the
# affordances (grabbable/openable/switchable) and "hands full"
RENDERING_VERSION = "ddcg-text-v5"
# What the critics read: the state text above plus the candidate's arguments, restated as the agent sees them now;
# v5: the state text no longer depends on the candidate, so one step's candidates share it (packed encoding)
CRITIC_RENDERING_VERSION = RENDERING_VERSION + "+candidate-now-v5"
HISTORY_SHOWN = 4  # recent executed actions kept in the text
ACTION_SEP = " || action: "  # between the state and the candidate in a critic input
NOW_SEP = " | now: "  # between the candidate and its arguments as seen now


class RenderingMismatch(ValueError):
    pass


def check_rendering(found: str | None, where: str, expected: str = RENDERING_VERSION) -> None:
    if found != expected:
        raise RenderingMismatch(f"{where} was trained on text rendering {found!r}, this code renders {expected!r}")


def _relevant(obs: Observation, goal_classes: set[str], action: Action | None) -> list:
    """Objects worth naming: goal objects and targets, what the action touches, containers and appliances."""
    ids = set(action.ids) if action is not None else set()
    keep = []
    for o in obs.objects:
        if o.id in ids or o.class_name in goal_classes or o.states:
            keep.append(o)
    return keep


# The affordance tags of the state text; an open/closed or on/off state already says CAN_OPEN or HAS_SWITCH.
_AFFORDANCE_TAGS = (
    ("GRABBABLE", "grabbable", ()),
    ("CAN_OPEN", "openable", ("OPEN", "CLOSED")),
    ("HAS_SWITCH", "switchable", ("ON", "OFF")),
)


def _affordance_tags(o) -> list[str]:
    if o.affords is None:
        return []
    return [
        tag for prop, tag, implied_by in _AFFORDANCE_TAGS if prop in o.affords and not set(o.states) & set(implied_by)
    ]


def render_state(
    goal_text: str,
    obs: Observation,
    history: Sequence[str],
    goal_classes: set[str] | None = None,
    action: Action | None = None,
    history_shown: int | None = HISTORY_SHOWN,
) -> str:
    """The state text; `history_shown` recent actions of the history (None: all of it)."""
    names = obs.known()
    parts = [
        f"goal: {goal_text}",
        "rooms: " + " ".join(f"{n}({i})" for n, i in obs.rooms),
        f"room: {obs.room[0]}({obs.room[1]})",
        "holding: "
        + (" ".join(f"{n}({i})" for n, i in obs.holding) or "nothing")
        + (" (hands full)" if len(obs.holding) >= 2 else ""),
    ]
    objs = []
    for o in _relevant(obs, goal_classes or set(), action):
        tags = [s.lower() for s in o.states] + [f"in {names.get(c, '?')}({c})" for c in o.inside]
        tags += [f"on {names.get(s, '?')}({s})" for s in o.on] + (["near"] if o.id in obs.reach else [])
        tags += _affordance_tags(o)
        objs.append(f"{o.class_name}({o.id})" + (f"[{','.join(tags)}]" if tags else ""))
    parts.append("see: " + " ".join(objs))
    # not "done:": that is the local planner's stop word, and the policy confused the two
    shown = history if history_shown is None else history[len(history) - history_shown :] if history_shown else []
    parts.append("history: " + (" ; ".join(shown) or "none"))
    return " | ".join(parts)


def visited_rooms(obs: Observation, history: Sequence[str]) -> list[tuple[str, int]]:
    """Rooms the history walked into, and the room the agent is in, in order of first visit. A function of
    the history and the observation only, so training and online prompts render it alike."""
    rooms = dict((i, n) for n, i in obs.rooms)
    seen: dict[int, str] = {}
    for item in history:
        verb, _, rest = item.partition(" ")
        if verb == "walk":
            try:
                i = parse_action("walk " + rest).ids[0]
            except (ActionParseError, IndexError):
                continue
            if i in rooms:
                seen.setdefault(i, rooms[i])
    seen.setdefault(obs.room[1], obs.room[0])
    return [(n, i) for i, n in seen.items()]


def render_visited(obs: Observation, history: Sequence[str]) -> str:
    return "visited: " + " ".join(f"{n}({i})" for n, i in visited_rooms(obs, history))


def short_action(action: Action) -> str:
    """Compact action text used in histories and as the planner's target: `putin plate(1001) dishwasher(150)`."""
    return " ".join([action.verb.lower()] + [f"{n}({i})" for n, i in action.args])


def candidate_now(obs: Observation, action_text: str) -> str:
    """Each argument of the candidate as the agent sees it now: `cupboard(127)[open,near]`, `cup(5)[held]`,
    `kitchen(11)[room]`, `cup(99)[unseen]`; "" when the text is not an action. "near"/"far" is the simulator's
    reach (`Observation.reach`). An object or room without the property the verb needs is "cannot <verb>", a
    put object not in hand is "not held", and "; hands full" ends the text when both hands hold something.
    Every fact here is also in the state text the planner reads (near, the affordance tags, what is held,
    hands full); this restates them for the candidate's own arguments, where the 3-layer critics read them
    (README, "what differs"). Parsed from the text, so a synthesized row and an online candidate with the
    same text read the same."""
    try:
        act = parse_action(action_text)
    except ActionParseError:
        return ""
    held = {i for _, i in obs.holding}
    rooms = {i for _, i in obs.rooms}
    seen = obs.by_id()
    verb, needed = act.verb.lower(), NEEDED_PROPERTY.get(act.verb)
    parts = []
    for k, (name, i) in enumerate(act.args):
        if i in held:
            tags = ["held"]
        elif i in rooms:
            tags = (["room", "here"] if i == obs.room[1] else ["room"]) + ([f"cannot {verb}"] if needed else [])
        elif i in seen:
            tags = [s.lower() for s in seen[i].states] + (["near"] if i in obs.reach else ["far"])
            affords = seen[i].affords
            tags += [f"cannot {verb}"] if needed and affords is not None and needed not in affords else []
        else:
            tags = ["unseen"]
        tags += ["not held"] if k == 0 and verb in PUT_VERBS and i not in held else []
        parts.append(f"{name}({i})[{','.join(tags)}]")
    return " ".join(parts) + ("; hands full" if len(obs.holding) >= 2 else "")


def render_critic_input(
    goal_text: str,
    obs: Observation,
    history: Sequence[str],
    action_text: str,
    goal_classes: set[str] | None = None,
    action: Action | None = None,
) -> str:
    """Critic input: the state text (the same for every candidate of a step), then the candidate (raw text if it
    did not parse) and, for an action, its arguments as seen now (`candidate_now`). `action` is accepted for
    the callers' convenience and not rendered into the state."""
    now = candidate_now(obs, action_text)
    return (
        render_state(goal_text, obs, history, goal_classes) + ACTION_SEP + action_text + (NOW_SEP + now if now else "")
    )


def candidate_text(critic_input: str) -> str:
    """The candidate's action text back out of a `render_critic_input` text."""
    return critic_input.partition(ACTION_SEP)[2].partition(NOW_SEP)[0]
