"""LID-style partial observation: rooms, the objects in the agent's room that are not inside
a closed container, what the agent holds, and the states of those objects; ids always shown."""

from __future__ import annotations

from dataclasses import dataclass, field

from virtualhome_eval.simulation.evolving_graph.environment import EnvironmentState, Relation, State

from pipeline.env.actions import NEEDED_PROPERTY

# Structure and clutter that no task touches; leaving them out keeps the text short enough
# for the critics' 128-256 token inputs without hiding anything an action of ours needs.
HIDDEN_CATEGORIES = frozenset(
    {"Walls", "Ceiling", "Floor", "Floors", "Doors", "Windows", "Lamps", "Decor", "Characters", "Rooms"}
)
_AFFORDANCES = frozenset(NEEDED_PROPERTY.values())  # the properties an ObjectView's `affords` keeps


@dataclass(frozen=True)
class ObjectView:
    id: int
    class_name: str
    states: tuple[str, ...] = ()
    inside: tuple[int, ...] = ()  # non-room containers it is inside
    on: tuple[int, ...] = ()  # surfaces it is on
    # Which of NEEDED_PROPERTY's properties the node has (None: not known); the state text tags them
    affords: frozenset[str] | None = None


@dataclass(frozen=True)
class Observation:
    room: tuple[str, int]
    rooms: tuple[tuple[str, int], ...]
    objects: tuple[ObjectView, ...]
    holding: tuple[tuple[str, int], ...]
    close: frozenset[int] = field(default_factory=frozenset)  # the agent's own CLOSE edges
    # What the simulator lets the agent act on: its CLOSE edges, plus what those objects are close to or carry
    # (virtualhome's loose `_is_character_close_to`); the text's "near". None: the same as `close`.
    within_reach: frozenset[int] | None = None

    @property
    def reach(self) -> frozenset[int]:
        return self.close if self.within_reach is None else self.within_reach

    def known(self) -> dict[int, str]:
        """id -> class name of everything the agent may refer to now (for name-only actions)."""
        ids = {o.id: o.class_name for o in self.objects}
        ids.update({i: n for n, i in self.rooms})
        ids.update({i: n for n, i in self.holding})
        return ids

    def by_id(self) -> dict[int, ObjectView]:
        return {o.id: o for o in self.objects}

    def render(self) -> str:
        names = self.known()
        lines = [
            "rooms: " + ", ".join(f"{n}({i})" for n, i in self.rooms),
            f"you are in: {self.room[0]}({self.room[1]})",
            "holding: " + (", ".join(f"{n}({i})" for n, i in self.holding) or "nothing"),
            "objects:",
        ]
        for o in self.objects:
            rel = [f"inside {names.get(c, '?')}({c})" for c in o.inside] + [
                f"on {names.get(s, '?')}({s})" for s in o.on
            ]
            extra = ", ".join(list(o.states) + rel + (["close"] if o.id in self.close else []))
            lines.append(f"  {o.class_name}({o.id})" + (f": {extra}" if extra else ""))
        return "\n".join(lines)


def _ids_from(state: EnvironmentState, node_id: int, relation: Relation) -> set[int]:
    return set(state.get_node_ids_from(node_id, relation))


def observe(state: EnvironmentState, char_id: int) -> Observation:
    nodes = {n.id: n for n in state.get_nodes()}
    room_ids = {i for i, n in nodes.items() if n.category == "Rooms"}
    rooms = tuple(sorted(((nodes[i].class_name, i) for i in room_ids), key=lambda r: r[1]))
    char_rooms = _ids_from(state, char_id, Relation.INSIDE) & room_ids
    if not char_rooms:
        raise RuntimeError("the character is not inside any room")
    room_id = min(char_rooms)
    held_ids = _ids_from(state, char_id, Relation.HOLDS_RH) | _ids_from(state, char_id, Relation.HOLDS_LH)
    close = frozenset(_ids_from(state, char_id, Relation.CLOSE))
    objects = []
    for nid, node in nodes.items():
        if node.category in HIDDEN_CATEGORIES or nid == char_id or nid in held_ids:
            continue
        inside = _ids_from(state, nid, Relation.INSIDE)
        if room_id not in inside:
            continue
        containers = inside - room_ids
        if any(State.CLOSED in nodes[c].states for c in containers if c in nodes):
            continue
        on = _ids_from(state, nid, Relation.ON) - room_ids
        objects.append(
            ObjectView(
                nid,
                node.class_name,
                tuple(sorted(s.name for s in node.states)),
                tuple(sorted(containers)),
                tuple(sorted(on & nodes.keys())),
                frozenset(p.name for p in node.properties) & _AFFORDANCES,
            )
        )
    shown = {o.id for o in objects}
    # The simulator's loose rule: an object close to, or on, something the agent is close to is within reach
    # (without it, a "far" object the simulator lets the agent open reads like one it refuses).
    close_to_close = set().union(*(_ids_from(state, c, Relation.CLOSE) for c in close))
    reach = frozenset(o.id for o in objects if o.id in close or o.id in close_to_close or set(o.on) & close)
    # Relations to hidden nodes (floors, walls) say nothing useful; keep those to shown objects.
    objects = [
        ObjectView(
            o.id,
            o.class_name,
            o.states,
            tuple(c for c in o.inside if c in shown),
            tuple(s for s in o.on if s in shown),
            o.affords,
        )
        for o in sorted(objects, key=lambda o: o.id)
    ]
    holding = tuple(sorted((nodes[i].class_name, i) for i in held_ids if i in nodes))
    return Observation((nodes[room_id].class_name, room_id), rooms, tuple(objects), holding, close, reach)
