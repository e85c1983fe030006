"""The expert's plan from a state, memoised per process (issue 28: the oracle rows plan from every candidate's
next state, and `ddcg_oracle` and `ddcg_oracle_cq` walk the same states of an episode in the same worker).

The key is the episode and the state's content: the nodes it has changed (with their states), the edges it has
removed from and added to the apartment's graph, and the executor's data. The simulator keeps the edge sets
canonical (adding back a removed base edge clears the removal), and a state is its base graph plus exactly this
content, so two states with one key are the same state: a hit returns what the expert would plan.
"""

from __future__ import annotations

from collections import OrderedDict

from pipeline.env.environment import VirtualHomeEnv
from pipeline.tasks.episode import Episode
from pipeline.tasks.expert import ExpertError, expert_plan_from

_MISSING = object()


def state_key(state) -> tuple:
    """What distinguishes `state` from its base graph, as a hashable value (independent of set order)."""
    nodes = frozenset((i, frozenset(n.states)) for i, n in state._new_nodes.items())
    removed = frozenset((k, frozenset(v)) for k, v in state._removed_edges_from.items() if v)
    added = frozenset((k, frozenset(v)) for k, v in state._new_edges_from.items() if v)
    data = tuple(sorted((repr(k), repr(v)) for k, v in state.executor_data.items()))
    return nodes, removed, added, data


def episode_key(episode: Episode) -> tuple:
    return episode.split, episode.episode_id, episode.apartment_path, episode.goal.to_json()


class ExpertPlanCache:
    """`plan_from(episode, env)` is `expert_plan_from(episode, env)`, computed once per (episode, state);
    an ExpertError is remembered too and raised again. Least recently used entries go past `max_entries`."""

    def __init__(self, max_entries: int = 50_000):
        self.max_entries = max_entries
        self._plans: OrderedDict[tuple, list[str] | ExpertError] = OrderedDict()
        self.hits = self.misses = 0

    def plan_from(self, episode: Episode, env: VirtualHomeEnv) -> list[str]:
        key = (episode_key(episode), state_key(env.state))
        found = self._plans.get(key, _MISSING)
        if found is _MISSING:
            self.misses += 1
            try:
                found = list(expert_plan_from(episode, env))
            except ExpertError as e:
                found = e
            self._plans[key] = found
            if len(self._plans) > self.max_entries:
                self._plans.popitem(last=False)
        else:
            self.hits += 1
            self._plans.move_to_end(key)
        if isinstance(found, ExpertError):
            raise found
        return list(found)


PLANS = ExpertPlanCache()  # one per process: every oracle of a worker shares it
