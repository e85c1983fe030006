"""Two hot spots of virtualhome-eval's evolving-graph simulator, done with the same result in less time.

- `DeleteEdges.apply_changes` calls `delete_edge` for every (from node, relation, to node) triple, and a walk
  deletes the character's edges to and from every node of the apartment (about 350 nodes x 3 relations x 2
  directions per step). Here each (from node, relation) is handled with set operations on the state's edge
  maps: an edge of the base graph is marked removed, any other is dropped from the added edges, exactly as
  `delete_edge` does one by one (its steps commute: each reads only the base graph).
- `EnvironmentState.change_state` deep-copies the state's edge maps (dicts of sets of ids), its changed nodes and
  its script objects; copied sets and nodes are the same copy without `copy.deepcopy`'s bookkeeping.

Only node enumerations that deleting edges cannot change take the fast path (any node, one node, the
character); anything else runs the original code. `install()` is called on importing `pipeline.env`.
"""

from __future__ import annotations

import copy

from virtualhome_eval.simulation.evolving_graph import environment as vh

_ORIGINAL = {"apply_changes": vh.DeleteEdges.apply_changes, "change_state": vh.EnvironmentState.change_state}
_STATIC = (vh.AnyNode, vh.NodeInstance, vh.CharacterNode)


def _delete(removed: dict, added: dict, base: dict, from_id: int, relation, to_ids: list[int], to_set) -> None:
    """`delete_edge(from, relation, to)` for every id in `to_ids` (`to_set`: the same ids). A set's iteration
    order depends on its history and the observation lists what it iterates, so elements are added in the same
    order and discarded one at a time (`difference_update` would also shrink the table)."""
    key = (from_id, relation)
    existing = base.get(key)
    if existing:
        for to_id in to_ids:
            if to_id in existing:
                removed.setdefault(key, set()).add(to_id)
    ids = added.get(key)
    if ids:
        for to_id in [t for t in ids if t in to_set and not (existing and t in existing)]:
            ids.discard(to_id)


def delete_edges(self: vh.DeleteEdges, state: vh.EnvironmentState, **kwargs) -> None:
    if not (isinstance(self.from_node, _STATIC) and isinstance(self.to_node, _STATIC)):
        return _ORIGINAL["apply_changes"](self, state, **kwargs)
    removed, added, base = state._removed_edges_from, state._new_edges_from, state._graph._edge_map
    to_ids = [n.id for n in self.to_node.enumerate(state)]
    to_set = set(to_ids)
    reverse = _reverse_edge_map(state._graph) if self.delete_reverse else None
    for n1 in self.from_node.enumerate(state):
        for relation in self.relations:
            _delete(removed, added, base, n1.id, relation, to_ids, to_set)
            if self.delete_reverse:
                _delete_into(removed, added, base, reverse, n1.id, relation, to_set)


def _reverse_edge_map(graph: vh.EnvironmentGraph) -> dict:
    """(to id, relation) -> the from ids of the base graph's edges, built once per graph: states never change
    their base graph (they record removed and added edges beside it)."""
    reverse = graph.__dict__.get("_reverse_edge_map")
    if reverse is None:
        reverse = {}
        for (from_id, relation), to_nodes in graph._edge_map.items():
            for to_id in to_nodes:
                reverse.setdefault((to_id, relation), set()).add(from_id)
        graph._reverse_edge_map = reverse
    return reverse


def _delete_into(removed, added, base, reverse, target: int, relation, to_set) -> None:
    """`delete_edge(n, relation, target)` for every id n in `to_set`: only the nodes with an edge into `target`
    (the base graph's, from `reverse`; the added ones, scanned) are touched, instead of calling `_delete` for
    every node of the apartment. Each touched set gains or loses only `target`, so the order of the nodes
    does not matter."""
    froms = reverse.get((target, relation))
    if froms:
        for from_id in froms & to_set:
            removed.setdefault((from_id, relation), set()).add(target)
    for (from_id, rel), ids in added.items():
        if rel == relation and target in ids and from_id in to_set:
            existing = base.get((from_id, relation))
            if not (existing and target in existing):
                ids.discard(target)


def _copy_node(node):
    """`copy.deepcopy(node)` for a changed node, without its bookkeeping: its sets (states, properties) rebuilt as
    deepcopy rebuilds them; its other attributes (strings, ids, the bounding box, which nothing mutates) shared."""
    new = object.__new__(type(node))
    new.__dict__.update({k: set(list(v)) if isinstance(v, set) else v for k, v in vars(node).items()})
    return new


def change_state(self: vh.EnvironmentState, changers, node=None, obj=None, in_place=False):
    if in_place:
        return _ORIGINAL["change_state"](self, changers, node, obj, in_place)
    new_state = vh.EnvironmentState(self._graph, self._name_equivalence, self.instance_selection)
    new_state._new_nodes = {i: _copy_node(n) for i, n in self._new_nodes.items()}
    # set(list(v)) is how deepcopy rebuilds a set: the same elements in the same iteration order
    new_state._removed_edges_from = {k: set(list(v)) for k, v in self._removed_edges_from.items()}
    new_state._new_edges_from = {k: set(list(v)) for k, v in self._new_edges_from.items()}
    new_state._script_objects = dict(self._script_objects)
    new_state.executor_data = copy.deepcopy(self.executor_data)
    if obj is not None and node is not None:
        new_state._script_objects[(obj.name, obj.instance)] = node.id
    new_state.apply_changes(changers)
    return new_state


def install() -> None:
    vh.DeleteEdges.apply_changes = delete_edges
    vh.EnvironmentState.change_state = change_state


def uninstall() -> None:
    """The simulator's own code again (tests compare the two)."""
    vh.DeleteEdges.apply_changes = _ORIGINAL["apply_changes"]
    vh.EnvironmentState.change_state = _ORIGINAL["change_state"]
