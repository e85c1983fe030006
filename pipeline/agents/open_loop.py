"""The open-loop program methods of Table 2: ProgPrompt and Tree-Planner.

Each writes whole programs before it acts. Under a chat backend the planner writes them (`propose_plan`, or
`propose` on an imagined history); under the `local` backend a program writer does
(pipeline.planners.program_writer), whose lines name classes and are grounded when they run
(pipeline.agents.program_executor), as ProgPrompt's executor grounds them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from pipeline.agents.base import (
    AgentBase,
    Decision,
    PlannerFailure,
    Turn,
    call_with_timeout,
    candidate_key,
    is_stop,
    record_proposals,
    send_top,
)
from pipeline.agents.program_executor import ProgramExecutor
from pipeline.env.actions import Action
from pipeline.planners.base import Candidate
from pipeline.planners.program_writer import (
    ProgramLine,
    ProgramLineError,
    apartment_objects,
    parse_line,
    program_line,
)
from pipeline.records import StepRecord
from pipeline.text import short_action


def written_programs(agent: AgentBase, writer, turn: Turn, rec: StepRecord, **sampling) -> list[list[str]]:
    """The writer's programs for the agent's episode from this turn's observation, timed and guarded like a
    planner call (a writer that raises or runs past the agent's timeout costs the step)."""
    ep = agent.episode
    objects = apartment_objects(turn.snapshot.state)
    rec.planner_calls += 1
    rec.goal_text = rec.goal_text or ep.goal_text
    t0 = time.perf_counter()
    try:
        return call_with_timeout(
            lambda: writer.write(ep.goal_text, turn.observation, ep.goal_classes(), objects, **sampling),
            agent.timeout_s,
        )
    except PlannerFailure:
        raise
    except Exception as e:
        raise PlannerFailure("exception", f"write_program raised {type(e).__name__}: {str(e)[:200]}") from None
    finally:
        rec.planner_seconds += time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------
class ProgPromptAgent(AgentBase):
    """ProgPrompt (Singh et al. 2023): one whole program, executed open loop, with assertions.

    `propose_plan` is called once (the chat backends use a program-style prompt from the planner's
    templates); its lines are sent in order, failed lines included, with no re-planning. Before
    each line, the assertions ProgPrompt's example programs teach are checked against the current
    observation, and the else-branch recovery is run when one fails:
        assert('close' to x)      else: find(x)      -> walk x        (grab, open, close, switchon/off)
        assert(x is 'closed')     else: close(x)     -> close x        (open; 'opened'/open for close,
                                                                        'switchoff'/switchoff for switchon, ...)
        assert(x in 'hands')      else: find/grab x  -> walk x; grab x (putin, putback, drink)
        assert(y is 'opened')     else: open(y)      -> open y         (putin into a closed y)
    As in the original (NVlabs/progprompt-vh, scripts/utils_execute.py), an assertion is checked
    against the current observed state just before its line, and a failed one runs its else-branch
    before the line. Each assertion fires at most once per line (a recovery that fails does not
    loop). Recovery actions are sent to the simulator and cost steps. The program is open loop, so
    it ends where the program ends ('plan_end', at its stop line or its last line; EPISODE_END).
    Differences: the original's LLM writes the assertions into its program and an LLM answers them from a
    state description; here they are generated from these templates and answered from the LID-style partial
    view.
    With a `writer` (the `local` backend) the program comes from it instead of the planner: its lines name
    classes and are grounded as each runs (ProgramExecutor); a line that does not parse or ground is skipped
    without a step, as the original skips "obj not found". A put whose object class is not in hand asserts
    that first, so its recovery (walk x; grab x) runs before the put is grounded, as in the original's
    programs, where the assertion precedes the line."""

    method = "progprompt"

    def __init__(
        self,
        planner,
        *,
        writer=None,
        assertions: bool = True,
        max_plan_steps: int | None = None,
        timeout_s: float | None = None,
    ):
        super().__init__(planner, timeout_s=timeout_s)
        self.writer, self.assertions, self.max_plan_steps = writer, assertions, max_plan_steps

    def reset(self, episode, rng):
        super().reset(episode, rng)
        self._program: list[Candidate] | None = None
        self._pc = 0
        self._fired: set[tuple[int, str]] = set()
        self._queue: list[tuple[Action | ProgramLine, str]] = []
        self._executor: ProgramExecutor | None = None
        self._grounded: dict[int, Action | str] = {}

    def _write(self, turn: Turn, rec: StepRecord) -> list[Candidate]:
        lines = written_programs(self, self.writer, turn, rec)[0]
        self._executor = ProgramExecutor(turn.snapshot.state, self.episode.goal, self.rng)
        return [Candidate(line, None) for line in lines]

    def _line_action(self, turn: Turn) -> Action | str | None:
        """Writer mode: the current line grounded (once, when it first comes up); a str says why it is skipped,
        None that its put needs the object in hand first."""
        line = self._program[self._pc]
        if self._pc not in self._grounded:
            try:
                parsed = parse_line(line.text)
            except ProgramLineError as e:
                return str(e)
            if self.assertions and parsed.verb in ("PUTIN", "PUTBACK", "DRINK"):
                x = parsed.classes[0]
                name = f"{x} in hands"
                held = {n for n, _ in turn.observation.holding}
                if x not in held and (self._pc, name) not in self._fired:
                    return None  # act() runs this assertion's recovery first
            self._grounded[self._pc] = self._executor.ground(parsed, {i for _, i in turn.observation.holding})
        return self._grounded[self._pc]

    def _class_assertion(self) -> tuple[str, list[ProgramLine]]:
        """Writer mode: a put or drink whose object class is not in hand asserts it; recovery: walk x; grab x."""
        line = parse_line(self._program[self._pc].text)
        x = line.classes[0]
        return f"{x} in hands", [ProgramLine("WALK", (x,)), ProgramLine("GRAB", (x,))]

    def _send(self, item: Action | ProgramLine, turn: Turn) -> Action | str:
        if isinstance(item, ProgramLine):
            return self._executor.ground(item, {i for _, i in turn.observation.holding})
        return item

    def _assertion(self, action: Action, obs) -> tuple[str, list[Action]] | None:
        """The first failing assertion for `action` with its recovery actions, or None."""
        held = {i for _, i in obs.holding}
        states = {o.id: o.states for o in obs.objects}
        verb = action.verb
        checks: list[tuple[str, bool, list[Action]]] = []
        if verb in ("PUTIN", "PUTBACK", "DRINK"):
            x = action.args[0]
            checks.append((f"{x[0]}({x[1]}) in hands", x[1] in held, [Action("WALK", (x,)), Action("GRAB", (x,))]))
        if verb in ("GRAB", "OPEN", "CLOSE", "SWITCHON", "SWITCHOFF"):
            x = action.args[0]
            checks.append((f"close to {x[0]}({x[1]})", x[1] in obs.reach, [Action("WALK", (x,))]))
            # the state the line needs, as the original's programs assert it (unknown states pass)
            now = states.get(x[1], ())
            need = {
                "OPEN": ("closed", "OPEN" not in now, "CLOSE"),
                "CLOSE": ("opened", "CLOSED" not in now, "OPEN"),
                "SWITCHON": ("switchoff", "ON" not in now, "SWITCHOFF"),
                "SWITCHOFF": ("switchon", "OFF" not in now, "SWITCHON"),
            }.get(verb)
            if need is not None:
                checks.append((f"{x[0]}({x[1]}) is {need[0]}", need[1], [Action(need[2], (x,))]))
        if verb in ("PUTIN", "PUTBACK"):
            y = action.args[1]
            checks.append((f"close to {y[0]}({y[1]})", y[1] in obs.reach, [Action("WALK", (y,))]))
            if verb == "PUTIN":
                checks.append(
                    (f"{y[0]}({y[1]}) is opened", "CLOSED" not in states.get(y[1], ()), [Action("OPEN", (y,))])
                )
        for name, ok, recovery in checks:
            if not ok and (self._pc, name) not in self._fired:
                return name, recovery
        return None

    def act(self, turn: Turn, rec: StepRecord) -> Decision:
        if self._program is None:
            limit = turn.steps_left if self.max_plan_steps is None else min(turn.steps_left, self.max_plan_steps)
            if self.writer is not None:
                cands = self._write(turn, rec)
            else:
                cands = self.propose_plan(self.context(turn, allow_stop=True), limit, rec)
            precs = record_proposals(rec, cands)
            program = []
            for c, p in zip(cands, precs):
                if is_stop(c):
                    p.verdict = "stop"
                    break
                p.verdict = "program"
                program.append(c)
            self._program = program
        skipped = []
        while self._queue:
            item, why = self._queue.pop(0)
            action = self._send(item, turn)
            if isinstance(action, str):  # a recovery line that does not ground
                skipped.append(f"{why}: {item.text()} skipped ({action})")
                continue
            return Decision(action=action, reason="; ".join([*skipped, why]))
        while self._pc < len(self._program):
            line = self._program[self._pc]
            if self._executor is None:  # the planner's program: grounded when written; None: text sent as written
                action = line.action if line.action is not None else send_top(line)
                if isinstance(action, str):
                    self._pc += 1
                    return Decision(action=action, reason=f"line {self._pc - 1}")
            else:
                action = self._line_action(turn)
            if action is None:  # writer mode: the put's object class is not in hand
                name, recovery = self._class_assertion()
                self._fired.add((self._pc, name))
                why = f"line {self._pc}: assert({name}) failed; recovery: " + "; ".join(r.text() for r in recovery)
                self._queue = [(r, why) for r in recovery]
                return self.act(turn, rec)
            if isinstance(action, str):
                skipped.append(f"line {self._pc} skipped: {action}")
                self._pc += 1
                continue
            if self.assertions and isinstance(action, Action):
                failed = self._assertion(action, turn.observation)
                if failed is not None:
                    name, recovery = failed
                    self._fired.add((self._pc, name))
                    why = f"line {self._pc}: assert({name}) failed; recovery: " + "; ".join(
                        short_action(a) for a in recovery
                    )
                    self._queue = [(a, why) for a in recovery[1:]]
                    return Decision(action=recovery[0], reason="; ".join([*skipped, why]))
            self._pc += 1
            return Decision(action=action, reason="; ".join([*skipped, f"line {self._pc - 1}"]))
        why = f"the program's {len(self._program)} lines are done"
        return Decision(stop="plan_end", reason="; ".join([*skipped, why]))


# ---------------------------------------------------------------------------------------------
@dataclass(eq=False)
class _Node:
    cand: Candidate | None
    parent: "_Node | None" = None
    children: list["_Node"] = field(default_factory=list)
    support: int = 0  # sampled plans through this node
    tried: bool = False
    snapshot: object = None  # the state after this node's action executed (root: the tree's start)
    observation: object = None
    found: int | None = None  # writer mode: the executor's last walk target after this node's action

    def child(self, c: Candidate) -> "_Node":
        k = candidate_key(c)
        for ch in self.children:
            if candidate_key(ch.cand) == k:
                return ch
        ch = _Node(c, self)
        self.children.append(ch)
        return ch


class TreePlannerAgent(AgentBase):
    """Tree-Planner (Hu et al. 2023): plan sampling, action-tree construction, grounded deciding.

    Plan sampling: `n_plans` plans from the current observation, open loop, action by action:
    plan 0 takes the planner's top candidate at each step (the greedy plan), the others sample
    among the `n_candidates` proposals with probability softmax(logprob / temperature), using the
    episode's seeded generator; a plan ends at the stop signal, an unparsable line, an action
    repeating the one before it, or `max_plan_len`. Planner calls are memoised by imagined history, so
    shared prefixes cost one call.
    Tree: the plans merged into a prefix tree; each node counts the plans through it.
    Grounded deciding: from the current node, send the untried child with the most support (ties:
    the greedy plan's), or with `decider="planner"` the child the planner rates most probable at the
    real current observation. A failed child is marked and its sibling tried (the state did not
    change). When a node has no untried child, backtrack: restore the snapshot taken when its parent
    was reached and try the parent's next child, up the tree. A leaf ends the episode ('plan_end');
    an exhausted tree is re-sampled from the current state up to `max_replans` times, then
    'tree_exhausted'. Differences: the original asks the LLM to decide at each fork from the
    observation (our `decider="planner"`, which the registry uses). Restoring the state on backtracking
    is what Tree-Planner's code does (utils/exec_utils.py:203, 273-277), a privilege of simulation;
    `restore_on_backtrack=False` turns it off: backtracking then only reaches siblings at the current
    state, then re-samples. The paper samples N = 50
    plans (N = 25 too) per task; params' `tree_planner_plans` sets `n_plans` (50), with no default here.
    A leaf of the tree is where a sampled plan ended, at its stop (open loop; EPISODE_END).
    With a `writer` (the `local` backend) the plans are its programs, sampled with `temperature` and `top_p`
    (Tree-Planner's code: 0.8 and 0.95): lines with an unknown verb are dropped and plans naming a class the
    apartment lacks are discarded, as the original's post-processing does; a child is grounded when it is
    sent (ProgramExecutor, which backtracking restores too), and one that does not ground counts as failed
    without a step. The planner decider then picks the first child whose class form is among the local
    policy's beams at the real observation."""

    method = "tree_planner"

    def __init__(
        self,
        planner,
        *,
        # params.yaml owns these (evaluation.tree_planner_plans, _temperature, _top_p, _restore,
        # planner.num_candidates; registry.make_agent passes them): no defaults. timeout_s=None (no limit) is the
        # library's own; make_agent always passes evaluation.planner_timeout_s
        n_plans: int,
        n_candidates: int,
        temperature: float,
        top_p: float,
        restore_on_backtrack: bool,
        timeout_s: float | None = None,
        max_plan_len: int = 30,
        decider: str = "support",
        max_replans: int = 1,
        writer=None,
    ):
        super().__init__(planner, timeout_s=timeout_s)
        if decider not in ("support", "planner"):
            raise ValueError(f"decider must be 'support' or 'planner', got {decider!r}")
        if temperature <= 0 or n_plans < 1:
            raise ValueError("need temperature > 0 and n_plans >= 1")
        self.n_plans, self.n, self.max_plan_len, self.temperature = n_plans, n_candidates, max_plan_len, temperature
        self.decider, self.max_replans, self.restore = decider, max_replans, restore_on_backtrack
        self.writer, self.top_p = writer, top_p

    def reset(self, episode, rng):
        super().reset(episode, rng)
        self._root: _Node | None = None
        self._cur: _Node | None = None
        self._pending: _Node | None = None
        self._replans = 0
        self._executor: ProgramExecutor | None = None

    def _build_written(self, turn: Turn, rec: StepRecord) -> _Node:
        root = _Node(None, snapshot=turn.snapshot, observation=turn.observation, found=self._executor.found)
        seed = int(self.rng.integers(2**31))
        programs = written_programs(
            self, self.writer, turn, rec, n=self.n_plans, temperature=self.temperature, top_p=self.top_p, seed=seed
        )
        for lines in programs:
            plan = []
            for text in lines:
                try:
                    plan.append(parse_line(text))
                except ProgramLineError:
                    continue
            known = all(c in self._executor.ids_of for line in plan for c in line.classes)
            for p in record_proposals(rec, [Candidate(" ; ".join(lines), None)], attempt=rec.planner_calls - 1):
                p.verdict = "sampled" if known and plan else "discarded"
            if not known:
                continue
            node, seen_here = root, set()
            for line in plan[: turn.steps_left]:
                node = node.child(Candidate(line.text(), None))
                if id(node) not in seen_here:
                    node.support += 1
                    seen_here.add(id(node))
        return root

    def _build(self, turn: Turn, rec: StepRecord) -> _Node:
        if self.writer is not None:
            return self._build_written(turn, rec)
        root = _Node(None, snapshot=turn.snapshot, observation=turn.observation)
        memo: dict[tuple[str, ...], list[Candidate]] = {}
        for i in range(self.n_plans):
            hist, node, seen_here = list(turn.history), root, set()
            for _ in range(min(self.max_plan_len, turn.steps_left)):
                h = tuple(hist)
                if h not in memo:
                    memo[h] = self.propose(self.context(turn, history=hist, allow_stop=True), self.n, rec)
                    for p in record_proposals(rec, memo[h], attempt=len(memo) - 1):
                        p.verdict = "sampled"
                cands = memo[h]
                if i == 0 or len(cands) == 1:
                    c = cands[0]
                else:
                    lp = np.array([c.logprob for c in cands]) / self.temperature
                    p = np.exp(lp - lp.max())
                    c = cands[int(self.rng.choice(len(cands), p=p / p.sum()))]
                if is_stop(c) or c.action is None:
                    break
                if hist and short_action(c.action) == hist[-1]:  # a degenerate loop: the plan ends here
                    break
                node = node.child(c)
                if id(node) not in seen_here:
                    node.support += 1
                    seen_here.add(id(node))
                hist.append(short_action(c.action))
        return root

    def _choose(self, turn: Turn, node: _Node, untried: list[_Node], rec: StepRecord) -> _Node:
        if self.decider == "planner" and len(untried) > 1:
            obs = node.observation if node.observation is not None else turn.observation
            hist = node.snapshot.history if node.snapshot is not None else turn.history
            cands = self.propose(self.context(turn, history=list(hist), observation=obs), self.n, rec)
            for p in record_proposals(rec, cands):
                p.verdict = "decider"
            written = self.writer is not None  # children name classes: match the beams' class form
            keys = {ch.cand.text if written else candidate_key(ch.cand): ch for ch in untried}
            for c in cands:
                k = (program_line(c.action).text() if c.action is not None else None) if written else candidate_key(c)
                if k in keys:
                    return keys[k]
        return max(untried, key=lambda ch: ch.support)  # max keeps the first of equals: the greedy plan's

    def act(self, turn: Turn, rec: StepRecord) -> Decision:
        if self._pending is not None:
            node, self._pending = self._pending, None
            if turn.last_result is not None and turn.last_result.executed:
                node.snapshot, node.observation = turn.snapshot, turn.observation
                node.found = self._executor.found if self._executor is not None else None
                self._cur = node
        if self._root is None:
            if self.writer is not None:
                self._executor = ProgramExecutor(turn.snapshot.state, self.episode.goal, self.rng)
            self._root = self._cur = self._build(turn, rec)
            if not self._root.children:
                return Decision(stop="planner_stop", reason="no sampled plan has an action")
        node, restore, skipped = self._cur, None, []
        while True:
            untried = [ch for ch in node.children if not ch.tried]
            if not untried:
                if not node.children:
                    return Decision(stop="plan_end", reason="reached a leaf of the action tree")
                if node.parent is None or not self.restore:
                    if self._replans >= self.max_replans:
                        return Decision(stop="tree_exhausted", reason="every branch of the action tree failed")
                    self._replans += 1
                    self._root = self._cur = node = self._build(turn, rec)
                    restore = None
                    rec.reason = "tree exhausted; re-sampled plans from the current state"
                    if not node.children:
                        return Decision(stop="planner_stop", reason="no re-sampled plan has an action")
                    continue
                node = node.parent
                restore = node.snapshot
                continue
            pick = self._choose(turn, node, untried, rec)
            pick.tried = True
            action = self._ground(pick, node, turn, restore is not None)
            if isinstance(action, str):  # a written line that does not ground: failed, without a step
                skipped.append(f"{pick.cand.text} skipped ({action})")
                continue
            break
        self._cur, self._pending = node, pick
        why = f"tree: support {pick.support}/{self.n_plans}" + (
            ", backtracked (state restored)" if restore is not None else ""
        )
        reason = "; ".join([*([rec.reason] if rec.reason else []), *skipped, why])
        return Decision(action=action, restore=restore, reason=reason)

    def _ground(self, pick: _Node, node: _Node, turn: Turn, restoring: bool) -> Action | str:
        """What sending `pick` from `node` sends; writer mode grounds its line (from the node's state when
        backtracking restores it)."""
        if self._executor is None:
            return send_top(pick.cand)
        obs = node.observation if restoring and node.observation is not None else turn.observation
        if restoring:
            self._executor.found = node.found
        return self._executor.ground(parse_line(pick.cand.text), {i for _, i in obs.holding})
