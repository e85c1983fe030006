"""ProgPrompt's grounding of a program line: class names to the ids of one apartment, when the line runs.

As ProgPrompt's executor (NVlabs/progprompt-vh, scripts/utils_execute.py:181-218): `walk x` goes to a random
object of class x and remembers it; a one-object line takes the only object of its class, else the one walked to,
else a random one; a put takes a held object of its first class (random among them; none held: the line is
skipped) and its second object by the one-object rule; a class the apartment lacks skips the line. The objects
are those of the whole apartment, as ProgPrompt's executor reads them from the environment's graph. Ours: a
class the goal names with an id grounds to that id (the goal names its target object; ProgPrompt's goals name none).
"""

from __future__ import annotations

import numpy as np

from pipeline.env.actions import Action
from pipeline.env.goals import Goal
from pipeline.planners.program_writer import ProgramLine, ProgramLineError, parse_line


class ProgramExecutor:
    def __init__(self, state, goal: Goal, rng: np.random.Generator):
        self.ids_of: dict[str, list[int]] = {}
        for node in state.get_nodes():
            self.ids_of.setdefault(node.class_name, []).append(node.id)
        for ids in self.ids_of.values():
            ids.sort()
        self.goal_ids = {p.target: p.target_id for p in goal.predicates if p.target_id is not None}
        self.rng = rng
        self.found: int | None = None  # the object the last walk went to

    def _pick(self, ids: list[int]) -> int:
        return ids[int(self.rng.integers(len(ids)))]

    def _one(self, cls: str) -> int | None:
        if cls in self.goal_ids:
            return self.goal_ids[cls]
        ids = self.ids_of.get(cls, [])
        if not ids:
            return None
        if len(ids) == 1:
            return ids[0]
        return self.found if self.found in ids else self._pick(ids)

    def ground(self, line: ProgramLine, held: set[int]) -> Action | str:
        """The action this line runs as now, or why it is skipped (the original's "obj not found" and
        "obj not in hand"). `held`: the ids in the agent's hands."""
        c = line.classes
        if not c:
            return Action(line.verb, ())
        if any(cls not in self.ids_of for cls in c):
            return f"no {next(cls for cls in c if cls not in self.ids_of)} in the apartment"
        if len(c) == 2:
            mine = [i for i in self.ids_of[c[0]] if i in held]
            if not mine:
                return f"no {c[0]} in hand"
            return Action(line.verb, ((c[0], self._pick(mine)), (c[1], self._one(c[1]))))
        if line.verb in ("WALK", "FIND"):
            self.found = self.goal_ids[c[0]] if c[0] in self.goal_ids else self._pick(self.ids_of[c[0]])
            return Action(line.verb, ((c[0], self.found),))
        return Action(line.verb, ((c[0], self._one(c[0])),))


def executable_lines(episode, lines: list[str], seed: int = 0) -> tuple[int, int, bool]:
    """Run a program from the episode's start as ProgPrompt's executor does (no assertions, failures go on):
    (lines that executed, lines, whether the goal held at the end). A line that does not parse or ground counts
    as not executed, as the original counts "obj not found" in its total."""
    env, _ = episode.make_env()
    executor = ProgramExecutor(env.state, episode.goal, np.random.default_rng(seed))
    executed = 0
    for text in lines:
        try:
            action = executor.ground(parse_line(text), {i for _, i in env.observe().holding})
        except ProgramLineError:
            continue
        if isinstance(action, Action) and env.step(action).executed:
            executed += 1
    return executed, len(lines), episode.goal.holds(env.state)


def program_metrics(writer, episodes, examples) -> dict:
    """The writer's greedy programs on `episodes` (with their `program_example`s): the share written exactly as
    the expert's plan by class, the share of lines that execute, and the share of episodes whose goal holds."""
    from pipeline.planners.program_writer import apartment_objects, split_program

    exact = executed = lines = solved = 0
    for ep, ex in zip(episodes, examples):
        env, obs = ep.make_env()
        program = writer.write(ep.goal_text, obs, ep.goal_classes(), apartment_objects(env.state))[0]
        exact += program == split_program(ex.target)
        done, n, ok = executable_lines(ep, program)
        executed, lines, solved = executed + done, lines + n, solved + ok
    n_eps = max(len(episodes), 1)
    return {
        "episodes": len(episodes),
        "exact_plan_rate": round(exact / n_eps, 4),
        "executable_line_rate": round(executed / max(lines, 1), 4),
        "goal_rate": round(solved / n_eps, 4),
        "mean_lines": round(lines / n_eps, 2),
    }
