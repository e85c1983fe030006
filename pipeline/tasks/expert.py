"""The expert: a short valid plan for every episode, found by acting in the simulator.

Strategy (greedy, privileged: it reads the full state):
  1. choose which objects go where: for every INSIDE/ON predicate, the missing count of objects
     of that class that do not already serve a predicate, those outside closed containers first;
  2. carry them in trips of at most two objects per target (the character has two hands); a
     closed container that receives two objects is opened before the trip (OPEN needs a free
     hand), one that receives one is opened on arrival; a container that is on is switched off
     before it is opened (the simulator refuses OPEN on a running appliance);
  3. objects inside a closed container: walk to the container, open it, grab;
  4. then CLOSE the CLOSED targets and SWITCHON the SWITCHED_ON targets (a SWITCHON on an open
     microwave works, an OPEN on a running one does not, hence last).
Every action is sent to the simulator; a WALK is added only when the next action is not
feasible from where the character stands (the simulator's closeness is loose: standing at a
counter is close to what stands on it and beside it). Before any action that names an id the
agent cannot see yet (LID's partial view), it walks into the room that holds it, a rule applied
while planning (`verify_plan` checks it on the built data).
Any action that fails raises `ExpertError` naming the episode. `verify_plan` replays a plan
from the initial state.

`shortest_plan_length` runs A* over a restricted action set (walk / grab / open / close /
switchon / switchoff / putin / putback on the goal-relevant ids and the rooms, naming only ids
in the observation) with a node budget, for the metrics' gap between the expert and the
shortest plan on small episodes.
"""

from __future__ import annotations

import heapq
import itertools

from virtualhome_eval.simulation.evolving_graph.environment import EnvironmentState, Relation, State

from pipeline.env.actions import Action
from pipeline.env.environment import VirtualHomeEnv
from pipeline.env.observation import HIDDEN_CATEGORIES
from pipeline.env.parser import parse_action
from pipeline.tasks.episode import Episode


class ExpertError(RuntimeError):
    """The expert could not solve an episode (a generator or expert bug): names the episode."""


class Unsolvable(ExpertError):
    """No plan exists from this state: an object the goal needs is trapped (see `_trapped`). The simulator lets
    an agent put an object INSIDE a closed container that cannot be opened (a kitchen counter), and then refuses
    to grab it there. Episodes start solvable; a policy can reach such a dead end."""


def _name(state: EnvironmentState, node_id: int) -> str:
    return state.get_node(node_id).class_name


def _act(state: EnvironmentState, verb: str, *ids: int) -> Action:
    return Action(verb, tuple((_name(state, i), i) for i in ids))


def _held(state: EnvironmentState, char_id: int) -> set[int]:
    return set(state.get_node_ids_from(char_id, Relation.HOLDS_RH)) | set(
        state.get_node_ids_from(char_id, Relation.HOLDS_LH)
    )


def _closed_containers(state: EnvironmentState, node_id: int, openable: bool = True) -> list[int]:
    """The closed containers `node_id` is inside: the ones that can be opened (default), or the ones that cannot."""
    out = []
    for c in sorted(state.get_node_ids_from(node_id, Relation.INSIDE)):
        n = state.get_node(c)
        can_open = "CAN_OPEN" in {p.name for p in n.properties}
        if n.category != "Rooms" and State.CLOSED in n.states and can_open == openable:
            out.append(c)
    return out


def _trapped(state: EnvironmentState, node_id: int) -> bool:
    return bool(_closed_containers(state, node_id, openable=False))


def _serves(state: EnvironmentState, episode: Episode, node_id: int) -> bool:
    """Does this object already count towards one of the goal's INSIDE/ON predicates?"""
    node = state.get_node(node_id)
    return any(
        p.obj == node.class_name and p.target_id in state.get_node_ids_from(node_id, Relation[p.kind])
        for p in episode.goal.predicates
    )


class _Expert:
    def __init__(self, episode: Episode, env: VirtualHomeEnv, trip_size: int = 2):
        self.episode = episode
        self.env = env
        self.trip_size = trip_size
        self.plan: list[str] = []
        self.rooms = {n.id for n in env.state.get_nodes_by_attr("category", "Rooms")}
        self.start: VirtualHomeEnv | None = None  # the episode's initial state, made when first needed

    @property
    def state(self) -> EnvironmentState:
        return self.env.state

    def fail(self, why: str):
        raise ExpertError(
            f"episode {self.episode.episode_id} ({self.episode.apartment}, goal: {self.episode.goal_text}): "
            f"expert failed: {why}; plan so far: {self.plan}"
        )

    def see(self, action: Action) -> None:
        """Before naming an id the agent cannot see, walk into the room that holds it (and, unless the
        action is itself a walk, up to it again), while planning, so the trip-size choice compares the
        final plans and no second replay is needed."""
        for i in action.ids:
            if not unseen_ids(self.state, self.env.char_id, [i], self.rooms):
                continue
            here = min(set(self.state.get_node_ids_from(self.env.char_id, Relation.INSIDE)) & self.rooms)
            holders = sorted(set(self.state.get_node_ids_from(i, Relation.INSIDE)) & self.rooms)
            if holders and holders[0] != here:
                self.do(_act(self.state, "WALK", holders[0]))
                if action.verb != "WALK":
                    self.do(_act(self.state, "WALK", i))

    def do(self, action: Action) -> None:
        self.see(action)
        result = self.env.step(action)
        if not result.executed:
            self.fail(f"{result.action} did not execute ({result.error_type}: {result.message})")
        self.plan.append(result.action)

    def near_then(self, action: Action, walk_to: int) -> None:
        """Do `action`, walking to `walk_to` first if it cannot run from here."""
        self.see(action)
        result, nxt = self.env.simulate(action)
        if result.executed:
            self.env.restore(nxt)
            self.plan.append(result.action)
            return
        self.do(_act(self.state, "WALK", walk_to))
        self.do(action)

    def ensure_open(self, container: int) -> None:
        node = self.state.get_node(container)
        if State.CLOSED not in node.states:
            return
        if State.ON in node.states:
            self.near_then(_act(self.state, "SWITCHOFF", container), container)
        self.near_then(_act(self.state, "OPEN", container), container)

    def fetch(self, obj: int) -> None:
        if obj in _held(self.state, self.env.char_id):
            return
        for c in _closed_containers(self.state, obj):
            self.ensure_open(c)
        self.near_then(_act(self.state, "GRAB", obj), obj)

    def deliver(self, obj: int, kind: str, target: int) -> None:
        t = self.state.get_node(target)
        if kind == "INSIDE" and "CAN_OPEN" in {p.name for p in t.properties} and State.CLOSED in t.states:
            self.ensure_open(target)
        self.near_then(_act(self.state, "PUTIN" if kind == "INSIDE" else "PUTBACK", obj, target), target)

    def choose_objects(self) -> list[tuple[int, str, int]]:
        """(object id, INSIDE/ON, target id) moves that complete every relation predicate."""
        state, moves, reserved = self.state, [], set()
        for p in self.episode.goal.predicates:
            if p.obj is None:
                continue
            need = p.count - p.progress(state)
            if need <= 0:
                continue
            free = [
                n.id
                for n in state.get_nodes_by_attr("class_name", p.obj)
                if n.id not in reserved and not _serves(state, self.episode, n.id) and not _trapped(state, n.id)
            ]
            held = _held(state, self.env.char_id)
            free.sort(key=lambda i: (i not in held, bool(_closed_containers(state, i)), i))
            if len(free) < need:
                trapped = [n.id for n in state.get_nodes_by_attr("class_name", p.obj) if _trapped(state, n.id)]
                if trapped:
                    raise Unsolvable(
                        f"episode {self.episode.episode_id}: only {len(free)} free {p.obj} for {p.key()}; "
                        f"{trapped} are trapped in closed containers that cannot be opened"
                    )
                self.fail(f"only {len(free)} free {p.obj} for {p.key()}")
            for i in free[:need]:
                reserved.add(i)
                moves.append((i, p.kind, p.target_id))
        return moves

    def needs_opening(self, kind: str, target: int) -> bool:
        t = self.state.get_node(target)
        return kind == "INSIDE" and "CAN_OPEN" in {p.name for p in t.properties} and State.CLOSED in t.states

    def put_away(self, obj: int) -> None:
        """Put a held object back where the episode started it; one that stood only in a room (a chair) goes
        on a surface of the room the agent is in."""
        place = self.initial_place(obj)
        if place is not None:
            self.deliver(obj, *place)
            return
        here = min(set(self.state.get_node_ids_from(self.env.char_id, Relation.INSIDE)) & self.rooms)
        surfaces = [
            n.id
            for n in self.state.get_nodes()
            if n.id != obj
            and "SURFACES" in {p.name for p in n.properties}
            and here in self.state.get_node_ids_from(n.id, Relation.INSIDE)
            and not unseen_ids(self.state, self.env.char_id, [n.id], self.rooms)
        ]
        state, length = self.state, len(self.plan)
        for surface in sorted(surfaces):
            try:
                self.near_then(_act(self.state, "PUTBACK", obj, surface), surface)
                return
            except ExpertError:
                self.env.restore(state)
                del self.plan[length:]
        self.fail(f"no place to put down held object {obj}")

    def initial_place(self, obj: int) -> tuple[str, int] | None:
        """(ON/INSIDE, place) of `obj` in the episode's initial state; None when it stood in a room only."""
        if self.start is None:
            self.start, _ = self.episode.make_env()
        s = self.start.state
        for rel in (Relation.ON, Relation.INSIDE):
            places = sorted(i for i in s.get_node_ids_from(obj, rel) if s.get_node(i).category != "Rooms")
            if places:
                return rel.name, places[0]
        return None

    def settle_hands(self) -> None:
        """From a state the policy reached: deliver what is held and serves a move, put the rest back, so
        every trip starts with free hands. A delivery that must open a closed target waits until a hand is free."""
        while held := _held(self.state, self.env.char_id):
            moves = {o: (k, t) for o, k, t in self.choose_objects() if o in held}
            ready = [o for o in sorted(held) if o in moves and not self.needs_opening(*moves[o])]
            if ready:
                self.deliver(ready[0], *moves[ready[0]])
            elif len(held) == 1 and next(iter(held)) in moves:
                o = next(iter(held))
                self.deliver(o, *moves[o])
            else:
                spare = [o for o in sorted(held) if o not in moves] or sorted(held)
                placeable = [
                    o for o in spare if len(held) == 1 or not self.needs_opening(*(self.initial_place(o) or ("ON", o)))
                ]
                self.put_away((placeable or spare)[0])

    def put_away_spares(self) -> None:
        """Put back what is held and serves no move."""
        needed = {o for o, _, _ in self.choose_objects()}
        for o in sorted(_held(self.state, self.env.char_id) - needed):
            self.put_away(o)

    def run(self) -> list[str]:
        """The plan from the current state. What is held joins the first trip to its target; when that cannot
        work (hands full with objects for two targets, a closed target and no free hand) the hands are emptied
        first (`settle_hands`)."""
        start = self.state
        try:
            return self._run(settle=False)
        except ExpertError:
            if not _held(start, self.env.char_id):
                raise
            self.env.restore(start)
            self.plan = []
            return self._run(settle=True)

    def _run(self, settle: bool) -> list[str]:
        self.settle_hands() if settle else self.put_away_spares()
        moves = self.choose_objects()
        held = _held(self.state, self.env.char_id)
        by_target: dict[tuple[str, int], list[int]] = {}
        for obj, kind, target in sorted(moves, key=lambda m: m[0] not in held):  # stable: targets of held first
            by_target.setdefault((kind, target), [])
        for obj, kind, target in moves:
            by_target[(kind, target)].append(obj)
        for (kind, target), objs in by_target.items():
            for trip in (objs[i : i + self.trip_size] for i in range(0, len(objs), self.trip_size)):
                if len(trip) == 2 and kind == "INSIDE":
                    self.ensure_open(target)  # both hands will be full on arrival
                for obj in trip:
                    self.fetch(obj)
                for obj in trip:
                    self.deliver(obj, kind, target)
        for p in self.episode.goal.predicates:
            if p.kind == "CLOSED" and State.CLOSED not in self.state.get_node(p.target_id).states:
                self.near_then(_act(self.state, "CLOSE", p.target_id), p.target_id)
            elif p.kind == "OPEN":
                self.ensure_open(p.target_id)
        for p in self.episode.goal.predicates:
            node = self.state.get_node(p.target_id)
            if p.kind == "SWITCHED_ON" and State.ON not in node.states:
                self.near_then(_act(self.state, "SWITCHON", p.target_id), p.target_id)
            elif p.kind == "SWITCHED_OFF" and State.OFF not in node.states:
                self.near_then(_act(self.state, "SWITCHOFF", p.target_id), p.target_id)
        if not self.episode.goal.holds(self.state):
            unmet = [
                p.key()
                for p, ok in zip(self.episode.goal.predicates, self.episode.goal.satisfied(self.state))
                if not ok
            ]
            self.fail(f"goal does not hold after the plan (unmet: {unmet})")
        return self.plan


def expert_plan(episode: Episode, env: VirtualHomeEnv | None = None) -> list[str]:
    """A short plan (script lines) that reaches the episode's goal from its initial state; raises ExpertError
    otherwise."""
    env, _ = episode.make_env(env)
    return expert_plan_from(episode, env)


def expert_plan_from(episode: Episode, env: VirtualHomeEnv) -> list[str]:
    """A short plan from the state `env` is in now (any state a policy can reach: objects in hand, in the
    wrong place, containers left open); [] when the goal already holds. `env` is left in that state.

    Carrying two objects per trip is usually shorter; carrying one (and opening a closed target on
    arrival with the free hand) sometimes is: then both are simulated and the shorter plan is kept."""
    start = env.state
    if episode.goal.holds(start):
        return []
    # the only case where one object per trip can win: two or more objects go into a closed container
    closed_inside = [
        p
        for p in episode.goal.predicates
        if p.kind == "INSIDE" and p.count - p.progress(start) > 1 and State.CLOSED in env.node(p.target_id).states
    ]
    try:
        best = _Expert(episode, env, 2).run()
        if closed_inside:
            env.restore(start)
            plan = _Expert(episode, env, 1).run()
            if len(plan) < len(best):
                best = plan
    finally:
        env.restore(start)
    return best


def expert_next_action(episode: Episode, env: VirtualHomeEnv) -> Action | None:
    """The expert's next action from the state `env` is in (None: the goal holds, the expert would stop)."""
    plan = expert_plan_from(episode, env)
    return parse_action(plan[0]) if plan else None


def unseen_ids(state: EnvironmentState, char_id: int, ids, rooms: set[int] | None = None) -> list[int]:
    """The ids among `ids` that are not in the agent's observation now (the rule of
    pipeline.env.observation, for a few ids at a time: rooms, held objects, and non-hidden objects
    INSIDE the agent's room that no closed container holds)."""
    if rooms is None:
        rooms = {n.id for n in state.get_nodes_by_attr("category", "Rooms")}
    room = min(set(state.get_node_ids_from(char_id, Relation.INSIDE)) & rooms)
    held = _held(state, char_id)
    out = []
    for i in ids:
        if i in rooms or i in held:
            continue
        node = state.get_node(i)
        inside = state.get_node_ids_from(i, Relation.INSIDE)
        if (
            node is None
            or node.category in HIDDEN_CATEGORIES
            or room not in inside
            or any(c not in rooms and State.CLOSED in state.get_node(c).states for c in inside)
        ):
            out.append(i)
    return out


def verify_plan(
    episode: Episode, plan: list[str] | None = None, env: VirtualHomeEnv | None = None, observable: bool = True
) -> None:
    """Replay `plan` (default: the episode's expert plan) from the initial state: every action must
    execute (and, with `observable`, name only ids in the observation at that step) and the goal
    must hold at the end, else ExpertError naming the episode."""
    plan = episode.expert_plan if plan is None else plan
    env, obs = episode.make_env(env)
    rooms = {i for _, i in obs.rooms}
    if episode.goal.holds(env.state):
        raise ExpertError(f"episode {episode.episode_id}: the goal already holds at the start")
    if not plan:
        raise ExpertError(f"episode {episode.episode_id}: empty expert plan")
    for k, line in enumerate(plan):
        if observable:
            action = parse_action(line)
            unseen = unseen_ids(env.state, env.char_id, action.ids, rooms)
            if unseen:
                raise ExpertError(
                    f"episode {episode.episode_id}: expert step {k} {line!r} names ids the agent "
                    f"cannot see there: {unseen}"
                )
        result = env.step(line)
        if not result.executed:
            raise ExpertError(
                f"episode {episode.episode_id}: expert step {k} {line!r} did not execute "
                f"({result.error_type}: {result.message})"
            )
    if not episode.goal.holds(env.state):
        raise ExpertError(
            f"episode {episode.episode_id}: goal {episode.goal_text!r} does not hold after the expert plan"
        )


# -- shortest plans on small episodes ---------------------------------------------------------


def _relevant_ids(episode: Episode, state: EnvironmentState) -> tuple[list[int], list[int], list[int]]:
    """(movable goal objects, containers/targets, everything relevant) for the restricted search."""
    objs, places = set(), set()
    for p in episode.goal.predicates:
        places.add(p.target_id)
        if p.obj is not None:
            for n in state.get_nodes_by_attr("class_name", p.obj):
                objs.add(n.id)
    for o in list(objs):
        for rel in (Relation.INSIDE, Relation.ON):
            places.update(i for i in state.get_node_ids_from(o, rel) if state.get_node(i).category != "Rooms")
    return sorted(objs), sorted(places), sorted(objs | places)


def _state_key(state: EnvironmentState, char_id: int, objs: list[int], places: list[int]):
    key = [
        frozenset(state.get_node_ids_from(char_id, r))
        for r in (Relation.CLOSE, Relation.INSIDE, Relation.HOLDS_RH, Relation.HOLDS_LH)
    ]
    for o in objs:
        key.append(
            tuple(frozenset(state.get_node_ids_from(o, r)) for r in (Relation.INSIDE, Relation.ON, Relation.CLOSE))
        )
    for c in places:
        key.append(frozenset(s.name for s in state.get_node(c).states))
    return tuple(key)


def _heuristic(episode: Episode, state: EnvironmentState, held: set[int]) -> int:
    """Admissible: each missing object needs a put, and a grab unless one of its class is held;
    each unmet state predicate needs an action."""
    h, missing_by_class = 0, {}
    for p in episode.goal.predicates:
        if p.obj is None:
            h += 0 if p.holds(state) else 1
        else:
            r = max(0, p.count - p.progress(state))
            h += r
            missing_by_class[p.obj] = missing_by_class.get(p.obj, 0) + r
    held_by_class = {}
    for i in held:
        c = state.get_node(i).class_name
        held_by_class[c] = held_by_class.get(c, 0) + 1
    return h + sum(max(0, r - held_by_class.get(c, 0)) for c, r in missing_by_class.items())


def shortest_plan_length(episode: Episode, budget: int = 3000, env: VirtualHomeEnv | None = None) -> int | None:
    """Length of a shortest plan over the restricted action set, or None when the budget
    (number of expanded states) runs out first.

    Like the expert's plans (see pipeline.tasks.observable), an action may name only ids in the
    agent's observation: rooms, what it holds, and the objects in its room outside closed
    containers; so walks to rooms are part of the action set."""
    env, _ = episode.make_env(env)
    start, char_id = env.state, env.char_id
    objs, places, relevant = _relevant_ids(episode, start)
    rooms = sorted(n.id for n in start.get_nodes() if n.category == "Rooms")
    room_set = set(rooms)
    relevant = [i for i in relevant if start.get_node(i).category not in HIDDEN_CATEGORIES]
    inside_targets = sorted({p.target_id for p in episode.goal.predicates if p.kind == "INSIDE"})
    on_targets = sorted({p.target_id for p in episode.goal.predicates if p.kind == "ON"})
    openable = [c for c in places if "CAN_OPEN" in {p.name for p in start.get_node(c).properties}]
    switchable = [c for c in places if "HAS_SWITCH" in {p.name for p in start.get_node(c).properties}]
    to_close = sorted({p.target_id for p in episode.goal.predicates if p.kind == "CLOSED"})
    to_switch_on = sorted({p.target_id for p in episode.goal.predicates if p.kind == "SWITCHED_ON"})

    def actions(state: EnvironmentState, held: set[int], last_walk: str | None):
        # Pruning that keeps optimality: a WALK's result depends only on its target, so after a walk
        # to an object another walk never helps (a walk to its room does the same), and after a walk
        # to a room only walks to objects may; CLOSE and SWITCHON only ever help a goal predicate,
        # SWITCHOFF only an OPEN.
        if last_walk is None:
            yield from (_act(state, "WALK", r) for r in rooms)
        if last_walk != "object":
            yield from (_act(state, "WALK", i) for i in relevant if i not in held)
        yield from (_act(state, "GRAB", o) for o in objs if o not in held)
        yield from (_act(state, "OPEN", c) for c in openable)
        yield from (_act(state, "CLOSE", c) for c in to_close)
        yield from (_act(state, "SWITCHON", c) for c in to_switch_on)
        yield from (_act(state, "SWITCHOFF", c) for c in switchable if c in openable)
        for o in sorted(held):
            yield from (_act(state, "PUTIN", o, t) for t in inside_targets)
            yield from (_act(state, "PUTBACK", o, t) for t in on_targets)

    counter = itertools.count()
    g_best = {_state_key(start, char_id, objs, places): 0}
    # entries: (f, -g: deeper first among equal f, tie-break, g, state, last action was a walk)
    frontier = [(_heuristic(episode, start, set()), 0, next(counter), 0, start, None)]
    expanded = 0
    while frontier:
        _, _, _, g, state, last_walk = heapq.heappop(frontier)
        if episode.goal.holds(state):
            return g
        if g > g_best.get(_state_key(state, char_id, objs, places), g):
            continue
        expanded += 1
        if expanded > budget:
            return None
        held = _held(state, char_id)
        for action in actions(state, held, last_walk):
            if unseen_ids(state, char_id, action.ids, room_set):
                continue
            env.restore(state)
            result, nxt = env.simulate(action)
            if not result.executed:
                continue
            key = _state_key(nxt, char_id, objs, places)
            if g + 1 < g_best.get(key, 1 << 30):
                g_best[key] = g + 1
                f = g + 1 + _heuristic(episode, nxt, _held(nxt, char_id))
                walk = None if action.verb != "WALK" else ("room" if action.ids[0] in room_set else "object")
                heapq.heappush(frontier, (f, -(g + 1), next(counter), g + 1, nxt, walk))
    return None
