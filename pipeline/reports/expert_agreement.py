"""How often the planner proposed the expert's next action, on the states a method's own episodes visited.

Each state is rebuilt by replaying the record's sent actions from the episode's start (the simulator is
deterministic; a failed action leaves the state as it was), and the expert plans from it
(`pipeline.tasks.expert.expert_next_action`). The planner's proposals are those of the step's first planner
call: one for `lid` (its top proposal), `planner.num_candidates` for `ddcg` (what its critics choose from).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

from tqdm import tqdm

from pipeline.critics.oracle import steps_to_goal
from pipeline.env.environment import VirtualHomeEnv
from pipeline.env.parser import parse_action
from pipeline.records import NOT_CONSIDERED
from pipeline.tasks.episode import Episode
from pipeline.tasks.expert import ExpertError, Unsolvable, expert_next_action

DEFINITIONS = {
    "states": "decision states of the method's episodes (steps whose first planner call gave proposals) where "
    "the expert has a next action",
    "dead_ends": "states from which no plan reaches the goal (an object shut in a container that cannot be "
    "opened); not in `states`",
    "expert_failures": "states the expert could not plan from for another reason (should be 0); not in `states`",
    "expert_top1_pct": "100 * states whose first proposal is the expert's next action / states",
    "expert_in_first_k_pct": "100 * states where the expert's next action is among the first call's proposals "
    "(k of them: `proposals_per_state`) / states",
    "proposals_per_state": "mean number of proposals of the first planner call, over `states`",
    "expert_in_considered_pct": "100 * states where the expert's next action is among every candidate the method "
    "considered at that step, over all its rounds (pipeline.records.candidates_considered) / states",
    "considered_per_state": "mean number of distinct candidates considered, over `states`",
    "ranked_states": "states where the expert's next action and at least one other candidate got a C_Q score "
    "(DGAP: its score) online, as the records hold it (int8 when scoring quantizes)",
    "cq_expert_top1_pct": "100 * ranked states where the expert's action has the highest score of those scored "
    "(ties count against it) / ranked_states",
    "planner_expert_top1_pct": "100 * ranked states where the expert's action is the most probable of those "
    "scored, in the planner's own order (ties count against it) / ranked_states",
    "expert_sole_shortest_pct": "100 * ranked states where no other scored candidate reaches the goal in as few "
    "steps as the expert's action, the expert planning the rest (pipeline.critics.oracle.steps_to_goal; the "
    "oracle C_Q's pass mark) / ranked_states",
    "cq_shortest_top1_pct": "100 * ranked states where C_Q's highest-scored candidate (ties: the more probable) "
    "is as short as the expert's action / ranked_states",
    "planner_shortest_top1_pct": "100 * ranked states where the most probable scored candidate (ties: the higher "
    "C_Q score) is as short as the expert's action / ranked_states",
    "room_walk_ranked": "ranked states where the expert's action walks into a room (which room is right depends on "
    "where the goal's objects are: unseen, or seen at an earlier step, which the state text does not recall)",
    "cq_shortest_top1_room_walk_pct": "cq_shortest_top1_pct over the room_walk_ranked states",
    "cq_shortest_top1_other_pct": "cq_shortest_top1_pct over the other ranked states",
}
_DEAD, _FAILED = "dead end", "expert failed"
# what agreement_counts adds up
COUNTS = (
    *("states", "top1", "in_first", "in_considered", "considered", "dead_ends", "expert_failures", "shown"),
    *("ranked", "cq_top1", "planner_top1_ranked"),
    *("sole_shortest", "cq_shortest", "planner_shortest", "room_walks", "cq_shortest_room_walks"),
)


def _strictly_first(scores: dict, key: str) -> bool:
    return all(scores[key] > v for k, v in scores.items() if k != key)


def scored_candidates(step: dict) -> dict[str, tuple[float, float]]:
    """action -> (C_Q score, log pi_llm) of the candidates a step considered that carry a score (first record)."""
    scored: dict[str, tuple[float, float]] = {}
    for p in step.get("proposals") or []:
        a, q = p.get("action"), p.get("quality")
        if a is not None and q is not None and p.get("verdict") not in NOT_CONSIDERED and a not in scored:
            scored[a] = (float(q), float(p.get("logprob") if p.get("logprob") is not None else -math.inf))
    return scored


def ranking_counts(step: dict, expert: str, scored: dict | None = None) -> tuple[int, int, int]:
    """(ranked, C_Q's top is the expert's, the planner's top is the expert's) for one step: the candidates it
    considered that carry a score (`scored_candidates`, given or computed), when the expert's is among them."""
    scored = scored_candidates(step) if scored is None else scored
    if expert not in scored or len(scored) < 2:
        return 0, 0, 0
    quality = {a: q for a, (q, _) in scored.items()}
    logprob = {a: lp for a, (_, lp) in scored.items()}
    return 1, int(_strictly_first(quality, expert)), int(_strictly_first(logprob, expert))


def shortest_counts(scored: dict, expert: str, episode: Episode, env: VirtualHomeEnv) -> dict[str, int]:
    """At a ranked step (`ranking_counts`; `scored`: its `scored_candidates`), with `env` in its state: whether the
    expert's action is the only scored candidate as short as itself, and whether C_Q's and the planner's top
    candidates are as short (the expert's own action always is). Ranking the expert's action first is stricter:
    two routes may be equally short."""
    steps = {a: steps_to_goal(episode, env, parse_action(a)) for a in scored}
    short = {a for a, n in steps.items() if n <= steps[expert]}
    cq_top = max(scored, key=lambda a: scored[a])
    planner_top = max(scored, key=lambda a: (scored[a][1], scored[a][0]))
    act = parse_action(expert)
    room_walk = act.verb == "WALK" and act.args[0][1] in {i for _, i in env.observe().rooms}
    return {
        "sole_shortest": int(short == {expert}),
        "cq_shortest": int(cq_top in short),
        "planner_shortest": int(planner_top in short),
        "room_walks": int(room_walk),
        "cq_shortest_room_walks": int(room_walk and cq_top in short),
    }


def replayed_states(episode: Episode, record: dict, env: VirtualHomeEnv) -> Iterator[tuple[tuple[str, ...], dict]]:
    """(executed actions so far, step record) per step, with `env` in the state the step was decided in."""
    episode.make_env(env)
    executed: tuple[str, ...] = ()
    for step in record.get("step_records") or []:
        if step.get("restored"):
            raise ValueError(f"{episode.episode_id}: a record that restores snapshots is not replayed step by step")
        state = env.state
        yield executed, step
        env.restore(state)
        action = step.get("action")
        if action is not None and env.step(action).executed:
            executed += (action,)
    if bool(episode.goal.holds(env.state)) != bool(record.get("success")):
        raise ValueError(f"{episode.episode_id}: replaying its record did not end where the record says it did")


def agreement_counts(records: list[dict], episodes: dict[str, Episode], desc: str = "expert agreement") -> dict:
    """The counts behind `expert_agreement`, which add up over any split of `records` into parts."""
    env, memo = VirtualHomeEnv(), {}
    counts = dict.fromkeys(COUNTS, 0)
    for r in tqdm(records, desc=desc, unit="episode", mininterval=5):
        ep = episodes[r["episode_id"]]
        for executed, step in replayed_states(ep, r, env):
            first = [p for p in step.get("proposals") or [] if p.get("attempt", 0) == 0]
            if not first:
                continue
            key = (ep.episode_id, executed)  # the state is a function of the executed actions
            if key not in memo:
                try:
                    a = expert_next_action(ep, env)
                    memo[key] = a.script() if a is not None else None
                except Unsolvable:
                    memo[key] = _DEAD
                except ExpertError:
                    memo[key] = _FAILED
            expert = memo[key]
            if expert is None:
                continue
            if expert in (_DEAD, _FAILED):
                counts["dead_ends"] += expert == _DEAD
                counts["expert_failures"] += expert == _FAILED
                continue
            actions = [p.get("action") for p in first]
            considered = {p.get("action") for p in step["proposals"] if p.get("verdict") not in NOT_CONSIDERED}
            counts["in_considered"] += expert in considered
            counts["considered"] += len(considered)
            counts["states"] += 1
            counts["shown"] += len(actions)
            counts["top1"] += actions[0] == expert
            counts["in_first"] += expert in actions
            scored = scored_candidates(step)
            ranked, cq_top, planner_top = ranking_counts(step, expert, scored)
            counts["ranked"] += ranked
            counts["cq_top1"] += cq_top
            counts["planner_top1_ranked"] += planner_top
            if ranked:
                for k, v in shortest_counts(scored, expert, ep, env).items():
                    counts[k] += v
    return counts


def summarise(counts: dict) -> dict:
    n = counts["states"]
    pct = lambda k: 100.0 * k / n if n else None  # noqa: E731
    others = counts["ranked"] - counts["room_walks"]
    ranked_pct = lambda k: 100.0 * counts[k] / counts["ranked"] if counts["ranked"] else None  # noqa: E731
    return {
        "states": n,
        "dead_ends": counts["dead_ends"],
        "expert_failures": counts["expert_failures"],
        "expert_top1_pct": pct(counts["top1"]),
        "expert_in_first_k_pct": pct(counts["in_first"]),
        "proposals_per_state": counts["shown"] / n if n else None,
        "expert_in_considered_pct": pct(counts["in_considered"]),
        "considered_per_state": counts["considered"] / n if n else None,
        "ranked_states": counts["ranked"],
        "cq_expert_top1_pct": ranked_pct("cq_top1"),
        "planner_expert_top1_pct": ranked_pct("planner_top1_ranked"),
        "expert_sole_shortest_pct": ranked_pct("sole_shortest"),
        "cq_shortest_top1_pct": ranked_pct("cq_shortest"),
        "planner_shortest_top1_pct": ranked_pct("planner_shortest"),
        "room_walk_ranked": counts["room_walks"],
        "cq_shortest_top1_room_walk_pct": (
            100.0 * counts["cq_shortest_room_walks"] / counts["room_walks"] if counts["room_walks"] else None
        ),
        "cq_shortest_top1_other_pct": (
            100.0 * (counts["cq_shortest"] - counts["cq_shortest_room_walks"]) / others if others else None
        ),
    }


def expert_agreement(records: list[dict], episodes: dict[str, Episode], desc: str = "expert agreement") -> dict:
    return summarise(agreement_counts(records, episodes, desc))


def expert_agreements(
    jobs: dict[str, list[dict]], episodes: dict[str, Episode], workers: int = 1, chunk: int = 25
) -> dict[str, dict]:
    """`expert_agreement` of each job (name -> records), its records replayed in chunks over `workers`
    processes (the expert's planning is pure Python and one core's work per chunk)."""
    parts = [(name, recs[i : i + chunk]) for name, recs in jobs.items() for i in range(0, len(recs), chunk)]
    totals = {name: dict.fromkeys(COUNTS, 0) for name in jobs}

    def need(recs):
        return {r["episode_id"]: episodes[r["episode_id"]] for r in recs}

    if workers <= 1 or len(parts) <= 1:
        results = [agreement_counts(recs, episodes, f"expert agreement {name}") for name, recs in parts]
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [
                pool.submit(agreement_counts, recs, need(recs), f"expert agreement {name}") for name, recs in parts
            ]
            results = [f.result() for f in futures]
    for (name, _), counts in zip(parts, results):
        for k, v in counts.items():
            totals[name][k] += v
    return {name: summarise(c) for name, c in totals.items()}
