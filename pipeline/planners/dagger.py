"""Training the local policy on its own states: DAgger (Ross, Gordon and Bagnell 2011).

Round 0 trains on the expert's demonstrations. Each later round rolls the current policy out on train
episodes (as the LID method runs it: `visit`, given by the flow, as is the validation score `score`, so that
this floor imports no agent), labels every state it visited with the expert's next action from
that state (`expert_next_action`), and trains on the union of all rounds' examples, on from the last
round's model. Each round's policy is scored on validation episodes; the best round is kept.
"""

from __future__ import annotations

import json
import random
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from pipeline.env.environment import VirtualHomeEnv
from pipeline.planners.base import PlannerContext
from pipeline.planners.local import LocalPlanner, PromptFormat, TrainExample, training_example
from pipeline.tasks.episode import Episode
from pipeline.tasks.expert import ExpertError, Unsolvable, expert_next_action


@dataclass
class VisitedState:
    episode: Episode
    state: object  # the simulator state (EnvironmentState), before the policy's action
    context: PlannerContext


@dataclass
class LabelStats:
    labelled: int = 0
    dead_ends: int = 0  # states from which no plan exists (`Unsolvable`): not labelled
    expert_failures: list[str] = field(default_factory=list)  # an expert bug: should stay empty (tested)


def expert_labels(states: list[VisitedState], fmt: PromptFormat, stats: LabelStats | None = None) -> list[TrainExample]:
    """Each visited state with the expert's next action from it. A dead end is skipped and counted; a state the
    expert fails on otherwise is skipped and its error kept in `stats.expert_failures`, so a long training run
    reports it instead of dying on it."""
    stats = stats if stats is not None else LabelStats()
    env, current, out = VirtualHomeEnv(), None, []
    for v in states:
        if v.episode is not current:  # the apartment's executor; the state is then the visited one
            current, _ = v.episode, v.episode.make_env(env)
        env.restore(v.state)
        try:
            action = expert_next_action(v.episode, env)
        except Unsolvable:
            stats.dead_ends += 1
            continue
        except ExpertError as e:
            stats.expert_failures.append(f"history {v.context.history[-4:]}: {e}"[:600])
            continue
        stats.labelled += 1
        out.append(training_example(v.context, action, fmt))
    return out


def aggregate(
    planner, episodes: list[Episode], fmt: PromptFormat, step_limit, seed: int, visit, desc: str = "rollouts"
) -> tuple[list[TrainExample], dict]:
    """Roll `planner` out on `episodes` (`visit(episode, planner, max_steps, seed)`: its VisitedStates, as
    pipeline.agents.visits.visited_states gives them), label what it visited; returns the examples and the
    rollouts' stats."""
    examples, successes, visited, labels = [], 0, 0, LabelStats()
    for k, ep in enumerate(tqdm(episodes, desc=desc, unit="episode")):
        states = visit(ep, planner, step_limit(len(ep.expert_plan)), seed + k)
        successes += bool(states) and ep.goal.holds(states[-1].state)
        visited += len(states)
        examples.extend(expert_labels(states, fmt, labels))
    return examples, {
        "episodes": len(episodes),
        "successes": successes,
        "visited_states": visited,
        "dead_ends": labels.dead_ends,
        "expert_failures": len(labels.expert_failures),
        "expert_failure_examples": labels.expert_failures[:3],
    }


def union(*parts: list[TrainExample]) -> list[TrainExample]:
    """The examples of all parts, each distinct (prompt, target) once, in first-seen order."""
    seen, out = set(), []
    for part in parts:
        for e in part:
            if (e.prompt, e.target) not in seen:
                seen.add((e.prompt, e.target))
                out.append(e)
    return out


def train_with_dagger(
    demos: list[TrainExample],
    val_examples: list[TrainExample],
    train_episodes: list[Episode],
    val_episodes: list[Episode],
    params,
    step_limit,
    num_candidates: int,
    out_dir: str | Path,
    visit,
    score,
    train_fn=None,
) -> dict:
    """Round 0 on `demos`, then `params.dagger.rounds` aggregation rounds; writes the best round's model to out_dir
    and returns the meta with every round's validation score. `visit`: as for `aggregate`; `score(planner,
    episodes, step_limit, seed, desc)`: a policy's validation result (pipeline.agents.visits.policy_success)."""
    from pipeline.planners.local import train_local_planner

    train_fn = train_fn or train_local_planner
    d, fmt = params.dagger, PromptFormat.from_params(params)
    out_dir = Path(out_dir)
    work = out_dir.parent / (out_dir.name + ".rounds")
    shutil.rmtree(work, ignore_errors=True)
    rng = random.Random(params.seed)
    data, rounds, prev = list(demos), [], None
    for r in range(d.rounds + 1):
        added = {}
        if r > 0:
            gatherer = LocalPlanner(prev, num_beams=d.rollout_beams)
            eps = rng.sample(train_episodes, min(d.episodes_per_round, len(train_episodes)))
            new, added = aggregate(gatherer, eps, fmt, step_limit, params.seed + 1000 * r, visit, f"round {r} rollouts")
            before = len(data)
            data = union(data, new)
            added |= {"labelled": len(new), "new_examples": len(data) - before}
        meta = train_fn(
            data, val_examples, params, work / f"round{r}", init_from=prev, epochs=None if r == 0 else d.epochs
        )
        prev = work / f"round{r}"
        val = score(LocalPlanner(prev, num_beams=num_candidates), val_episodes, step_limit, 0, f"round {r} validation")
        rounds.append(
            {
                "round": r,
                "examples": len(data),
                "train_seconds": meta["train_seconds"],
                "val_loss": meta["val_loss"],
                "aggregation": added,
                "validation": val,
            }
        )
    best = max(rounds, key=lambda x: (x["validation"]["successes"], x["validation"]["goal_progress"], -x["round"]))
    shutil.rmtree(out_dir, ignore_errors=True)
    shutil.copytree(work / f"round{best['round']}", out_dir)
    shutil.rmtree(work, ignore_errors=True)
    meta = json.loads((out_dir / "planner_meta.json").read_text())
    meta["dagger"] = {
        "rounds": [{k: v for k, v in r.items() if k != "train_seconds"} for r in rounds],
        "kept_round": best["round"],
        "selected_by": "validation SR, then goal progress",
    }
    (out_dir / "planner_meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return {**meta, "dagger": {**meta["dagger"], "rounds": rounds}}
