"""A deliberately bad policy for tests: random verbs on random objects it can see, and an early stop now and then.
Its rollouts reach the states a trained policy's mistakes reach: objects in hand, in the wrong place, containers
left open, appliances switched on, walks abandoned mid-trip."""

import random

from pipeline.env.actions import ARITY, PAPER_PRIMITIVES, Action
from pipeline.planners.base import Candidate, PlannerUsage

VERBS = [v for v in PAPER_PRIMITIVES if v not in ("TURNTO", "DRINK")]  # the verbs that change the state


class RandomPlanner:
    name = "random"

    def __init__(self, seed: int, stop_rate: float = 0.02):
        self.rng = random.Random(seed)
        self.stop_rate = stop_rate
        self.usage = PlannerUsage()

    def propose(self, ctx, n: int = 1):
        if self.rng.random() < self.stop_rate:
            return [Candidate("done", None, 0.0, "stop")]
        known = sorted(ctx.observation.known().items())
        grabbable = [(o.class_name, o.id) for o in ctx.observation.objects if o.affords and "GRABBABLE" in o.affords]
        last = ctx.history[-1] if ctx.history else ""
        walked_to = [g for g in grabbable if last == f"walk {g[0]}({g[1]})"]
        if walked_to and self.rng.random() < 0.8:  # grab what it just walked to: hands fill up
            return [Candidate(f"[GRAB] <{walked_to[0][0]}> ({walked_to[0][1]})", Action("GRAB", (walked_to[0],)))]
        if grabbable and self.rng.random() < 0.3:
            target = self.rng.choice(grabbable)
            return [Candidate(f"[WALK] <{target[0]}> ({target[1]})", Action("WALK", (target,)))]
        held = [(n_, i) for n_, i in ctx.observation.holding]
        verb = self.rng.choice(VERBS + ["WALK", "WALK", "GRAB", "GRAB"])  # walks and grabs: full hands, mid-trip
        if ARITY[verb] == 2:
            first = (
                self.rng.choice(held) if held and self.rng.random() < 0.8 else tuple(reversed(self.rng.choice(known)))
            )
            second = tuple(reversed(self.rng.choice(known)))
            action = Action(verb, (first, second))
        else:
            action = Action(verb, (tuple(reversed(self.rng.choice(known))),))
        return [Candidate(action.script(), action)]

    def propose_plan(self, ctx, max_steps):
        return []
