"""Make an expert plan refer only to what the agent can see, as a policy under LID's partial view must.

The expert plans with the full graph: it may `walk` straight to an object in another room,
whose id is not in the observation. A policy trained on such a step would have to guess an
unseen id. Before each action that names an id not in the current observation, this inserts a
walk to the room that holds it (the rooms are always in the observation), as LID's agent does.
"""
from __future__ import annotations

from virtualhome_eval.simulation.evolving_graph.environment import Relation

from pipeline.env.actions import Action
from pipeline.env.environment import VirtualHomeEnv
from pipeline.env.parser import parse_action
from pipeline.tasks.episode import Episode


def _room_of(env: VirtualHomeEnv, node_id: int, rooms: dict[int, str]) -> int | None:
    inside = set(env.state.get_node_ids_from(node_id, Relation.INSIDE))
    hit = sorted(inside & rooms.keys())
    return hit[0] if hit else None


def make_observable(episode: Episode, plan: list[str], env: VirtualHomeEnv | None = None) -> list[str]:
    env, obs = episode.make_env(env)
    rooms = {i: n for n, i in obs.rooms}
    out = []
    for line in plan:
        action = parse_action(line)
        known = obs.known()
        for _, node_id in action.args:
            if node_id in known:
                continue
            room = _room_of(env, node_id, rooms)
            if room is not None and room != obs.room[1]:
                walks = [Action("WALK", ((rooms[room], room),))]
                if action.verb != "WALK":  # the expert relied on being close to it: walk up to it again
                    walks.append(Action("WALK", ((env.node(node_id).class_name, node_id),)))
                for walk in walks:
                    if env.step(walk).executed:
                        out.append(walk.script())
                obs = env.observe()
                known = obs.known()
        result = env.step(action)
        if not result.executed:
            raise RuntimeError(f"episode {episode.episode_id}: {line!r} fails once room walks are added ({result.message})")
        out.append(line)
        obs = env.observe()
    return out
