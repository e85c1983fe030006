"""Critic rows at the states the planner visits: labelled by the simulator and by the expert's plan from that
state (pipeline.critics.visited)."""

import numpy as np

from pipeline.agents.visits import visited_states
from pipeline.critics.synthesis import COLUMNS
from pipeline.critics.visited import VISITED, visited_rows
from pipeline.env.parser import parse_action
from pipeline.planners.base import Candidate
from pipeline.tasks.expert import expert_next_action
from pipeline.text import candidate_text, short_action
from tests.fixtures import KITCHEN, MICROWAVE, kitchen_episode

# off the expert's order: the plate before the microwave (the expert walks to the microwave and opens it first)
SCRIPT = [f"[WALK] <dining_room> ({KITCHEN})", "[WALK] <plate> (901)", "[GRAB] <plate> (901)"]
REFUSED = f"[PUTIN] <plate> (901) <microwave> ({MICROWAVE})"  # the microwave is closed
DETOUR = "[WALK] <bathroom> (1)"  # feasible, never the expert's


class ScriptPlanner:
    name = "script"

    def __init__(self):
        self.allow_stop = []

    def propose(self, ctx, n=4):
        self.allow_stop.append(ctx.allow_stop)
        k = min(len(ctx.history), len(SCRIPT) - 1)
        texts = [SCRIPT[k], REFUSED, "grab the", DETOUR][:n]
        out = []
        for t in texts:
            try:
                out.append(Candidate(t, parse_action(t), 0.0))
            except Exception:
                out.append(Candidate(t, None, 0.0, "unparsable"))
        return out


def flat_similarity(a, others):
    return np.full(len(others), 0.5)


def test_visited_rows_are_labelled_from_the_state_they_were_judged_in():
    ep = kitchen_episode(1, "visited")
    planner = ScriptPlanner()
    df = visited_rows(
        [ep],
        planner,
        visit=visited_states,
        max_steps=4,
        candidates=4,
        seed=0,
        similarity=flat_similarity,
        progress=False,
    )
    assert planner.allow_stop and not any(planner.allow_stop)
    assert list(df.columns) == COLUMNS  # the synthesized rows' columns: the flow concatenates the two
    assert (df.perturbation == VISITED).all() and not df.text.duplicated().any()
    # replay the script's executed prefix: each state's expert row is the expert's next action from there
    env, _ = ep.make_env()
    experts_by_depth, differs = {}, False
    for t, line in enumerate(SCRIPT):
        a = expert_next_action(ep, env)
        experts_by_depth[t] = short_action(a)
        differs |= a.script() != parse_action(ep.expert_plan[t]).script()
        assert env.step(line).executed
    experts_by_depth[len(SCRIPT)] = short_action(expert_next_action(ep, env))  # the refused grab changes nothing
    assert differs, "the script must leave the expert's path, or the test cannot tell the two labels apart"
    experts = df[df.kind == "expert"]
    assert (experts.score == 10).all() and set(experts.action) <= set(experts_by_depth.values())
    for t, want in experts_by_depth.items():
        assert want in set(experts.action), (t, want)
    # the simulator's verdicts: the refused put, the unparsable text and the grab of the plate in hand (the last
    # state) are hard negatives; the detour is feasible everywhere
    neg = df[df.kind == "hard_negative"]
    refused = {short_action(parse_action(REFUSED)), "grab the", "grab plate(901)"}
    assert set(neg.action) == refused and (neg.feasible == 0).all()
    assert (neg[neg.action == "grab the"].score == 0.0).all() and (neg[neg.action != "grab the"].score >= 1).all()
    sub = df[df.kind == "suboptimal"]
    assert set(sub.action) == {short_action(parse_action(DETOUR))} and len(sub) == len(experts_by_depth)
    assert (sub.feasible == 1).all() and (sub.score == 6.0).all()  # 3 + 6 x the flat similarity 0.5
    assert all(candidate_text(t) == a for t, a in zip(df.text, df.action))
