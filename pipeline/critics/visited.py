"""Critic rows from the states the planner visits (issue 32, ours: DAgger for the critics).

The synthesized rows sit at the expert's own states, but online the critics judge the states the planner
reaches, often off the expert's path. Here the trained planner plays LID (`pipeline.agents.visits.
visited_states`, given by the flow) on train episodes; at each state it decided in, the candidates it
proposes there (the stop not offered) are labelled as the synthesis labels its rows, against the expert's
next action *from that state* (`expert_next_action`, which plans from the state `env` is in):
  - the expert's action: 10 (kind expert), added when the planner did not propose it;
  - a candidate the simulator executes: the paper's similarity label, 3-9 (suboptimal);
  - one it refuses: 1-2, and an unparsable one 0 (hard_negative).
Rows are deduplicated by their text (state and candidate); `perturbation` is "visited".
"""

from __future__ import annotations

import random
from dataclasses import replace

import pandas as pd
from tqdm import tqdm

from pipeline.critics.synthesis import COLUMNS, SentenceSimilarity, natural, similarity_score
from pipeline.env.environment import VirtualHomeEnv
from pipeline.tasks.episode import Episode
from pipeline.tasks.expert import ExpertError, expert_next_action
from pipeline.text import render_critic_input, short_action

VISITED = "visited"


def visited_rows(
    episodes: list[Episode],
    planner,
    *,
    visit,
    max_steps: int,
    candidates: int,
    seed: int,  # synthesis.seed (params.yaml owns it)
    similarity: SentenceSimilarity | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Rows (synthesis.COLUMNS) at every state the planner visits as LID on `episodes`, `candidates` of its
    proposals per state. States where the goal holds or from which the expert finds no plan give none.
    `visit(episode, planner, max_steps, seed)`: the states, as pipeline.agents.visits.visited_states gives them
    (an argument, so that this floor imports no agent)."""

    rng = random.Random(f"{seed}-visited")
    similarity = similarity or SentenceSimilarity()
    env = VirtualHomeEnv()
    rows: list[dict] = []
    seen: set[str] = set()
    for ep in tqdm(episodes, desc="visited states", disable=not progress, mininterval=5):
        ep.make_env(env)
        classes = ep.goal_classes()
        for visited in visit(ep, planner, max_steps, seed):
            env.restore(visited.state)
            if ep.goal.holds(env.state):
                continue
            try:
                expert = expert_next_action(ep, env)
            except ExpertError:  # a dead end: no label to give
                continue
            if expert is None:
                continue
            ctx = replace(visited.context, allow_stop=False)
            proposed = [c for c in planner.propose(ctx, candidates) if c.action is not None or c.text.strip()]

            def add(action_text, action, feasible, score, kind):
                text = render_critic_input(ep.goal_text, ctx.observation, ctx.history, action_text, classes, action)
                if text in seen:
                    return
                seen.add(text)
                rows.append(
                    {
                        "text": text,
                        "feasible": feasible,
                        "score": float(score),
                        "kind": kind,
                        "perturbation": VISITED,
                        "episode_id": ep.episode_id,
                        "split": "train",
                        "action": action_text,
                    }
                )

            add(short_action(expert), expert, 1, 10.0, "expert")
            feasible = [c.action for c in proposed if c.action is not None and c.action != expert]
            feasible = [a for a in dict.fromkeys(feasible) if env.is_feasible(a)]
            if feasible:
                sims = similarity(natural(expert), [natural(a) for a in feasible])
                for a, sim in zip(feasible, sims):
                    add(short_action(a), a, 1, similarity_score(float(sim)), "suboptimal")
            for c in proposed:
                if c.action is None:
                    add(c.text.strip(), None, 0, 0.0, "hard_negative")
                elif c.action != expert and not env.is_feasible(c.action):
                    add(short_action(c.action), c.action, 0, 1.0 + rng.random(), "hard_negative")
    return pd.DataFrame(rows, columns=COLUMNS)
