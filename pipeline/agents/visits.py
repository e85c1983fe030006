"""The states the LID agent visits with a planner, and its success: rollouts that training (DAgger's
aggregation and validation, pipeline.planners.dagger), the critics' visited rows and the planner benchmark
need, given to them as arguments from this floor."""

from __future__ import annotations

from tqdm import tqdm

from pipeline.agents.lid import LIDAgent
from pipeline.agents.rollout import executed_as, rollout
from pipeline.env.environment import VirtualHomeEnv
from pipeline.planners.base import PlannerContext
from pipeline.planners.dagger import VisitedState
from pipeline.planners.local import PromptFormat, training_example
from pipeline.stop import DONE
from pipeline.tasks.episode import Episode
from pipeline.tasks.expert import Unsolvable, expert_next_action


def visited_states(episode: Episode, planner, max_steps: int, seed: int) -> list[VisitedState]:
    """Every state the LID agent with `planner` decides in on `episode`, rebuilt by replaying the actions its
    record says were sent (the simulator is deterministic; a failed action leaves the state as it was)."""
    record = rollout(episode, LIDAgent(planner), max_steps, seed)
    env, obs = episode.make_env()
    history: list[str] = []
    out = []
    for step in record.step_records:
        ctx = PlannerContext(episode.goal, episode.goal_text, obs, list(history), [], episode.goal_classes())
        out.append(VisitedState(episode, env.state, ctx))
        if step.action is None:
            continue
        if env.step(step.action).executed:
            item = executed_as(step.action)
            if item is not None:
                history.append(item)
            obs = env.observe()
    if episode.goal.holds(env.state) != record.success:
        raise RuntimeError(f"episode {episode.episode_id}: replaying the rollout did not reach the state it ended in")
    if record.success:  # where the goal holds the expert's label is the stop word
        ctx = PlannerContext(episode.goal, episode.goal_text, obs, list(history), [], episode.goal_classes())
        out.append(VisitedState(episode, env.state, ctx))
    return out


def policy_success(planner, episodes: list[Episode], step_limit, seed: int, desc: str = "validation") -> dict:
    """The LID agent's SR and mean goal progress with `planner` on `episodes`."""
    sr, progress = 0, 0.0
    for k, ep in enumerate(tqdm(episodes, desc=desc, unit="episode")):
        rec = rollout(ep, LIDAgent(planner), step_limit(len(ep.expert_plan)), seed + k)
        sr += rec.success
        progress += sum(rec.goal_progress) / max(1, sum(rec.goal_counts))
    n = len(episodes)
    return {"episodes": n, "successes": sr, "sr": round(100 * sr / n, 1), "goal_progress": round(100 * progress / n, 1)}


def own_state_metrics(planner, episodes: list[Episode], step_limit, seed: int = 0) -> dict:
    """On the states the LID agent visits with `planner`: how often the expert's next action is the top proposal
    and among the top 4, and the share of top-1 proposals that are infeasible (the simulator refuses them) or
    poor (feasible but not the expert's action, or a stop before the goal holds). Percentages, over the decision
    states where the goal does not hold."""
    env, current = VirtualHomeEnv(), None
    n = top1 = top4 = infeasible = poor = 0
    for k, ep in enumerate(tqdm(episodes, desc="own states", unit="episode")):
        for v in visited_states(ep, planner, step_limit(len(ep.expert_plan)), seed + k):
            if ep.goal.holds(v.state):
                continue
            if ep is not current:
                current, _ = ep, ep.make_env(env)
            env.restore(v.state)
            try:
                expert = expert_next_action(ep, env)
            except Unsolvable:  # a dead end: no expert action to compare with
                continue
            target = training_example(v.context, expert, PromptFormat()).target  # anonymised ids, as the policy writes
            cands = planner.propose(v.context, 4)
            texts = [
                training_example(v.context, c.action, PromptFormat()).target if c.action else c.text for c in cands
            ]
            n += 1
            top1 += bool(texts) and texts[0] == target
            top4 += target in texts
            if cands and cands[0].action is not None:
                env.restore(v.state)
                ok = env.simulate(cands[0].action)[0].executed
                infeasible += not ok
                poor += ok and texts[0] != target
            elif cands:  # a premature stop is poor, text that is no action infeasible
                poor += cands[0].text == DONE
                infeasible += cands[0].text != DONE
    pct = lambda k: round(100 * k / n, 1) if n else None  # noqa: E731
    return {
        "states": n,
        "expert_top1_pct": pct(top1),
        "expert_in_top4_pct": pct(top4),
        "top1_infeasible_pct": pct(infeasible),
        "top1_poor_pct": pct(poor),
    }
