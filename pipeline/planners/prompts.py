"""The paper's prompt templates (appendix A.1, Figures 2-4), filled from a PlannerContext, and the
prompting strategy shared by the LLM backends (`openai`, `hf`).

Templates (`PlannerBackend.prompt`):
  general           Figure 2, General Task Planning: rules, memory, few-shot examples, state, task.
  reasoner_planner  Figure 3, two calls per step: a Reasoner names the next sub-task from the goal and
                    the actions done; a Planner turns that sub-task into the next action.
  replanning        Figure 4, Replanning: the allowed actions, rules, and the history of the actions
                    that failed or were rejected with the reason, then "a better, single next action".
Every template asks for ONE next action in the paper's prompt form `grab('plate(id:123)')`; the reply
is read by `extract_action`, so prose or code fences around the action are fine. `program_prompt` is
the ProgPrompt-style open-loop prompt used by `propose_plan`.

Where the paper's text is elided ("(Rules from planner_rule)", the examples) we write our own and say
so; the few-shot examples are small, fixed and hand-written. Figure 4 shows no environment state; the
replanning prompt adds Figure 2/3's "remember the key object locations and states" line, since an
action needs the ids that only the observation gives.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pipeline.env.observation import Observation
from pipeline.env.parser import ActionParseError, extract_action
from pipeline.planners.base import Candidate, PlannerContext
from pipeline.stop import DONE, is_stop_text

TEMPLATES = ("general", "reasoner_planner", "replanning")
RECENT_SHOWN = 8  # executed actions shown in a prompt
MAX_CANDIDATE_TEXT = 300  # characters of an unparsed reply kept in Candidate.text

ACTION_PRIMITIVES = (
    "walk <obj>, grab <obj>, switchon <obj>, switchoff <obj>, open <obj>, close <obj>, "
    "turnto <obj>, drink <obj>, putin <obj> <obj>, putback <obj> <obj>"
)

# Figure 2's rules (spelling fixed, `kitchencabinet` written as our class name `kitchen_cabinet`).
PAPER_RULES = (
    "# remember if the key object INSIDE kitchen_cabinet, you should open the kitchen_cabinet first or\n"
    "# the key object INSIDE room, you should walk to the room\n"
    "# and different id represent different items, so note the id number.\n"
    "# remember you should grab only one item at a time and you can not open a cabinet that has\n"
    "# been opened"
)
# Figure 4's rules.
REPLANNING_RULES = (
    "# remember you should grab only one item at a time.\n"
    "# you can not open a cabinet that has been opened.\n"
    "# if the key object is INSIDE another object, you should open it first."
)
# Ours: the paper elides the rest of its planner_rule; these state VirtualHome's preconditions.
OUR_RULES = (
    "# walk to an object before you grab, open, close, switch or put something into or onto it.\n"
    "# putin <obj> <container> puts the object you hold inside the container;"
    " putback <obj> <surface> puts it on the surface.\n"
    "# objects inside a closed container are not listed until you open it."
)
FORMAT_LINE = "# Just provide the single action command in the format like grab('plate(id:123)')."
STOP_LINE = "# If the task goal is already complete, answer done()."  # ours: the stop, where it is offered

# A fixed, hand-written example (prompt text, not data): ids are made up, above any apartment's
# (at most 430) and the task objects added to it, so a model cannot copy a real one.
_EXAMPLE_STATE = (
    "rooms: kitchen(911), bedroom(973)\n"
    "you are in: kitchen(911)\n"
    "holding: nothing\n"
    "objects:\n"
    "  kitchen_counter(904)\n"
    "  plate(9001): on kitchen_counter(904)\n"
    "  dishwasher(950): CLOSED, OFF\n"
    "  microwave(997): CLOSED, OFF"
)
_EXAMPLE_GOAL = "put 1 plate inside the dishwasher(950), turn on the microwave(997)"
_EXAMPLE_SUBTASKS = ("put plate inside the dishwasher", "turn on the microwave")
_EXAMPLE_PLAN = (
    (
        "put plate inside the dishwasher",
        (
            "walk('plate(id:9001)')",
            "grab('plate(id:9001)')",
            "walk('dishwasher(id:950)')",
            "open('dishwasher(id:950)')",
            "putin('plate(id:9001)', 'dishwasher(id:950)')",
            "close('dishwasher(id:950)')",
        ),
    ),
    (
        "turn on the microwave",
        (
            "walk('microwave(id:997)')",
            "switchon('microwave(id:997)')",
        ),
    ),
)
_EXAMPLE_ACTIONS = tuple(a for _, acts in _EXAMPLE_PLAN for a in acts)


def few_shot_general() -> str:
    lines = [f"# Example task goal: {_EXAMPLE_GOAL}", "# Example environment state:"]
    lines += ["#   " + ln for ln in _EXAMPLE_STATE.splitlines()]
    lines.append("# Example actions, one per step:")
    lines += [f"#   {a}" for a in _EXAMPLE_ACTIONS]
    lines.append(
        "# Example: after walk('plate(id:9001)') and grab('plate(id:9001)') the single next action is "
        "walk('dishwasher(id:950)')."
    )
    return "\n".join(lines)


def few_shot_reasoner() -> str:
    done = ", ".join(_EXAMPLE_PLAN[0][1])
    return "\n".join(
        [
            f"# Task goal: {_EXAMPLE_GOAL}",
            "# Step-by-step plan: " + "; ".join(f"{i}. {s}" for i, s in enumerate(_EXAMPLE_SUBTASKS, 1)),
            "# Completed actions: none",
            f"# Next sub-task: {_EXAMPLE_SUBTASKS[0]}",
            f"# Completed actions: {done}",
            f"# Next sub-task: {_EXAMPLE_SUBTASKS[1]}",
        ]
    )


def few_shot_planner() -> str:
    lines = ["# Environment state:"] + ["#   " + ln for ln in _EXAMPLE_STATE.splitlines()]
    for sub, acts in _EXAMPLE_PLAN:
        lines.append(f"# Task: {sub}")
        lines += [f"#   {a}" for a in acts]
    return "\n".join(lines)


def few_shot_program() -> str:
    lines = [
        "objects = ['kitchen(id:911)', 'bedroom(id:973)', 'kitchen_counter(id:904)', 'plate(id:9001)', "
        "'dishwasher(id:950)', 'microwave(id:997)']",
        "",
        f"def {function_name(_EXAMPLE_GOAL)}():",
    ]
    asserts = {
        "grab('plate(id:9001)')": "# assert: close to plate(id:9001), else walk('plate(id:9001)')",
        "open('dishwasher(id:950)')": "# assert: dishwasher(id:950) is CLOSED, else skip open",
        "switchon('microwave(id:997)')": "# assert: close to microwave(id:997), else walk('microwave(id:997)')",
    }
    for i, (sub, acts) in enumerate(_EXAMPLE_PLAN, 1):
        lines.append(f"    # {i}: {sub}")
        for a in acts:
            if a in asserts:
                lines.append(f"    {asserts[a]}")
            lines.append(f"    {a}")
    return "\n".join(lines)


@dataclass(frozen=True)
class Prompt:
    """Chat messages plus a cue that ends the plain-text form (for LMs without a chat template)."""

    messages: tuple[dict[str, str], ...]
    cue: str = ""
    kind: str = ""  # which template and call made it, e.g. "replanning", "reasoner", "program"

    def text(self) -> str:
        body = "\n\n".join(m["content"] for m in self.messages)
        return f"{body}\n{self.cue}" if self.cue else body + "\n"

    def as_list(self) -> list[dict[str, str]]:
        return [dict(m) for m in self.messages]


def _user(content: str, cue: str, kind: str) -> Prompt:
    return Prompt(({"role": "user", "content": content.strip()},), cue, kind)


# --- pieces filled from the context -------------------------------------------------------------

_SHORT_ARG_RE = re.compile(r"([A-Za-z][A-Za-z0-9_]*)\((\d+)\)")


def prompt_form(short: str) -> str:
    """`putin plate(1001) dishwasher(150)` (pipeline.text.short_action) ->
    `putin('plate(id:1001)', 'dishwasher(id:150)')`. Text in any other shape is returned unchanged."""
    parts = short.strip().split(None, 1)
    if not parts:
        return short
    args = _SHORT_ARG_RE.findall(parts[1]) if len(parts) > 1 else []
    if len(parts) > 1 and _SHORT_ARG_RE.sub("", parts[1]).strip():
        return short.strip()
    return f"{parts[0].lower()}(" + ", ".join(f"'{n}(id:{i})'" for n, i in args) + ")"


def recent_actions(history: Sequence[str], k: int = RECENT_SHOWN) -> str:
    shown = list(history)[-k:]
    if not shown:
        return "none"
    skipped = len(history) - len(shown)
    head = [f"({skipped} earlier actions not shown)"] if skipped else []
    return "\n".join(head + [prompt_form(h) for h in shown])


def failed_actions(feedback: Sequence[str]) -> str:
    return "\n".join(f"- {f}" for f in feedback) if feedback else "none"


_STATE_NAME = {"CLOSED": "CLOSED", "OPEN": "OPEN", "SWITCHED_ON": "ON", "SWITCHED_OFF": "OFF"}


def observed_subgoals(ctx: PlannerContext) -> tuple[list[str], list[str]]:
    """(completed, remaining) goal predicates as text, judged only from what the agent sees now."""
    obs: Observation = ctx.observation
    by_id = obs.by_id()
    done, todo = [], []
    for p in ctx.goal.predicates:
        if p.obj is not None:
            rel = "inside" if p.kind == "INSIDE" else "on"
            n = sum(1 for o in obs.objects if o.class_name == p.obj and p.target_id in getattr(o, rel))
            ok = n >= p.count
        else:
            o = by_id.get(p.target_id)
            ok = o is not None and _STATE_NAME[p.kind] in o.states
        (done if ok else todo).append(f"{p.text()} ({p.target}(id:{p.target_id}))")
    return done, todo


def _current_sub_goal(ctx: PlannerContext) -> str:
    _, todo = observed_subgoals(ctx)
    return todo[0] if todo else ctx.goal_text


def format_line(ctx: PlannerContext) -> str:
    """How to answer; the stop is mentioned only where the agent offers it (`ctx.allow_stop`)."""
    return FORMAT_LINE + ("\n" + STOP_LINE if ctx.allow_stop else "")


def _rejected_block(ctx: PlannerContext) -> str:
    if not ctx.feedback:
        return ""
    return "\n# Rejected at this step (do not repeat them):\n" + "\n".join(f"# - {f}" for f in ctx.feedback)


# --- the templates -------------------------------------------------------------------------------


def general_prompt(ctx: PlannerContext, few_shot: bool = True) -> Prompt:
    """Figure 2, asking for the single next action."""
    done, _ = observed_subgoals(ctx)
    recent = recent_actions(ctx.history)
    if ctx.feedback:
        recent += "\n" + "\n".join(f"{f}  (score: rejected)" for f in ctx.feedback)
    body = f"""# Long-term Memory
# Action Primitives:
from actions import {ACTION_PRIMITIVES}

# Rules:
{PAPER_RULES}
{OUR_RULES}

# Overall Task Goal:
{ctx.goal_text}

# Completed Sub-goals:
{"; ".join(done) or "none observed"}

# Recently Executed Actions (Optional, with scores):
{recent}

# Short-term Memory
# Few-shot Examples:
{few_shot_general() if few_shot else "none"}

# Current Environment State:
# remember the key object locations and states: {ctx.observation.render()}

# Current Task
# The task goal: {_current_sub_goal(ctx)}
{_rejected_block(ctx)}
# Give the single next action.
{format_line(ctx)}"""
    return _user(body, "Next action: ", "general")


def reasoner_prompt(ctx: PlannerContext, few_shot: bool = True) -> Prompt:
    """Figure 3, first call: the next sub-task from the goal and the actions done (no feedback, so
    every retry within a step asks the same question and replays from the cache)."""
    body = f"""# Now you are a task planning assistant, responsible for inferring the execution steps of a task.
# You should mimic the provided examples and, based on the task objectives, understand the
total task goal first, generate the next sub-task.

# There are some examples:
{few_shot_reasoner() if few_shot else "# none"}

# Imitate these examples to generate a step-by-step plan.
# Task goal: {ctx.goal_text}
# Completed actions: {", ".join(prompt_form(h) for h in ctx.history[-RECENT_SHOWN:]) or "none"}
# Answer with the next sub-task only, one line."""
    return _user(body, "# Next sub-task: ", "reasoner")


def parse_subtask(reply: str, fallback: str) -> str:
    """The first non-empty line of the Reasoner's reply, without numbering or a label."""
    for line in reply.splitlines():
        line = re.sub(r"^[\s#>*\-`]*(?:(?:next\s+)?sub-?task\s*:?\s*)?(?:\d+[.)]\s*)?", "", line, flags=re.IGNORECASE)
        line = line.strip().strip("`*\"'").strip()
        if line:
            return line[:200]
    return fallback


def subtask_planner_prompt(ctx: PlannerContext, subtask: str, few_shot: bool = True) -> Prompt:
    """Figure 3, second call: the next action for the reasoned sub-task."""
    body = f"""# Now you are a task planning assistant. You should mimic the examples I provide and
generate a sequence of actions based on the target instructions and environmental
information. Pay attention to the task objectives and environmental information.

# And remember if the key object INSIDE kitchen_cabinet, you should open the kitchen_cabinet
first or the key object INSIDE room, you should walk to the room.
{REPLANNING_RULES}
{OUR_RULES}
# Allowed actions: {ACTION_PRIMITIVES}

# There are some examples:
{few_shot_planner() if few_shot else "# none"}

# Imitate these examples to generate an action list.

# Now the task is: {subtask}
# (overall task goal: {ctx.goal_text})
# remember the key object locations and states: {ctx.observation.render()}
# Actions done so far:
{recent_actions(ctx.history)}
{_rejected_block(ctx)}
# Give the single next action of that list.
{format_line(ctx)}"""
    return _user(body, "Next action: ", "reasoner_planner")


def replanning_prompt(ctx: PlannerContext, few_shot: bool = True) -> Prompt:
    """Figure 4."""
    example = f"\n# Example:\n{few_shot_general()}\n" if few_shot else ""
    body = f"""# You are a task planning assistant. Your goal is to complete the task: '{ctx.goal_text}'.
The current sub-goal is: '{_current_sub_goal(ctx)}'.

# Here are the only actions you are allowed to use:
{ACTION_PRIMITIVES}

Here are some important rules:
{REPLANNING_RULES}
{OUR_RULES}
{example}
# remember the key object locations and states: {ctx.observation.render()}

# Recently executed actions:
{recent_actions(ctx.history)}

# Here is the history of recent actions and why they were bad:
{failed_actions(ctx.feedback)}

# Based on this information, please provide a better, single next action to take FROM THE
ALLOWED LIST.
# Do not repeat the failed actions.
{format_line(ctx)}"""
    return _user(body, "Next action: ", "replanning")


def function_name(goal_text: str) -> str:
    name = re.sub(r"[^a-z0-9]+", "_", re.sub(r"\(\d+\)", "", goal_text).lower()).strip("_")  # ids are no part of a name
    return (name or "task")[:80]


def program_prompt(ctx: PlannerContext, max_steps: int, few_shot: bool = True) -> Prompt:
    """ProgPrompt-style: action imports, the visible objects, an example program with assertions as
    comments, then the header of the task's function for the model to complete, one action per line."""
    known = ctx.observation.known()
    objects = ", ".join(f"'{n}(id:{i})'" for i, n in sorted(known.items()))
    state = "\n".join("# " + ln for ln in ctx.observation.render().splitlines())
    done = "".join(f"    {prompt_form(h)}  # done\n" for h in ctx.history)
    rejected = "".join(f"    # failed: {f}\n" for f in ctx.feedback)
    body = f"""from actions import {ACTION_PRIMITIVES}

# Rules:
{PAPER_RULES}
{OUR_RULES}
# Write each action as a call such as grab('plate(id:123)'), one per line, at most {max_steps} actions.
# Assertions are comments: check them yourself and write the else-branch action when it is needed.

{few_shot_program() + chr(10) + chr(10) if few_shot else ""}# Current environment state:
{state}
objects = [{objects}]

# Complete the body of the next function: the remaining actions only, one per line, nothing else.
def {function_name(ctx.goal_text)}():
    # goal: {ctx.goal_text}
{done}{rejected}"""
    return Prompt(({"role": "user", "content": body.rstrip()},), "    ", "program")


def step_prompt(template: str, ctx: PlannerContext, few_shot: bool = True) -> Prompt:
    """The one-call templates."""
    if template == "general":
        return general_prompt(ctx, few_shot)
    if template == "replanning":
        return replanning_prompt(ctx, few_shot)
    raise ValueError(f"unknown one-call prompt template {template!r}; expected general or replanning")


# --- the strategy shared by the backends ---------------------------------------------------------


@dataclass(frozen=True)
class Reply:
    """One completion from a backend."""

    text: str
    logprob: float = 0.0
    error: str | None = None


# complete(prompt, n, max_new_tokens, known) -> up to n replies; a failed call is one Reply with error set.
# `known` (the observation's id -> class map) lets a backend with token scores stop summing log-probabilities
# at the end of the action's line (see action_line_end); None for whole programs.
Complete = Callable[[Prompt, int, int, "dict[int, str] | None"], list[Reply]]


def _clip(text: str) -> str:
    text = text.strip()
    return text if len(text) <= MAX_CANDIDATE_TEXT else text[: MAX_CANDIDATE_TEXT - 3] + "..."


def candidates_from_replies(replies: Sequence[Reply], known: dict[int, str]) -> list[Candidate]:
    """Parse each reply; dedupe by action (unparsed ones by text), keeping the most probable; most probable first.
    A reply that says the task is done is the stop Candidate (text `done`, no action)."""
    best: dict[object, Candidate] = {}
    for r in replies:
        if r.error is not None:
            cand = Candidate(_clip(r.text), None, r.logprob, r.error)
            dedupe_key: object = ("error", r.error)
        elif is_stop_text(r.text):
            cand, dedupe_key = Candidate(DONE, None, r.logprob, "stop"), ("stop",)
        else:
            try:
                action = extract_action(r.text, known)
                cand, dedupe_key = Candidate(action.prompt(), action, r.logprob), action
            except ActionParseError as e:
                cand, dedupe_key = Candidate(_clip(r.text), None, r.logprob, str(e)), ("text", r.text.strip())
        if dedupe_key not in best or cand.logprob > best[dedupe_key].logprob:
            best[dedupe_key] = cand
    return sorted(best.values(), key=lambda c: -c.logprob)


def propose_with(
    complete: Complete, ctx: PlannerContext, n: int, template: str, max_new_tokens: int, few_shot: bool = True
) -> list[Candidate]:
    n = max(1, int(n))
    if template == "reasoner_planner":
        reasoned = complete(reasoner_prompt(ctx, few_shot), 1, max_new_tokens, None)
        ok = [r for r in reasoned if r.error is None]
        subtask = parse_subtask(ok[0].text, _current_sub_goal(ctx)) if ok else _current_sub_goal(ctx)
        prompt = subtask_planner_prompt(ctx, subtask, few_shot)
    else:
        prompt = step_prompt(template, ctx, few_shot)
    known = ctx.observation.known()
    return candidates_from_replies(complete(prompt, n, max_new_tokens, known), known)[:n]


_SKIP_LINE_RE = re.compile(r"^(?:#|```|def\s|assert\b|else\b|from\s|import\s|objects\s*=|return\b|pass\b|\"\"\"|''')")


def plan_from_reply(reply: Reply, known: dict[int, str], max_steps: int) -> list[Candidate]:
    """The actions of a program-style reply, one Candidate per action line (lines that are not code are skipped)."""
    if reply.error is not None:
        return [Candidate(_clip(reply.text), None, 0.0, reply.error)]
    steps: list[Candidate] = []
    for raw in reply.text.splitlines():
        line = raw.strip()
        if not line or _SKIP_LINE_RE.match(line):
            if line.startswith("def ") and steps:
                break  # the model went on to write another function
            continue
        line = re.sub(r"\s+#.*$", "", line).strip()
        if is_stop_text(line):
            break
        try:
            action = extract_action(line, known)
            steps.append(Candidate(action.prompt(), action))
        except ActionParseError as e:
            steps.append(Candidate(_clip(line), None, 0.0, str(e)))
        if len(steps) >= max_steps:
            break
    if not steps:
        steps.append(Candidate(_clip(reply.text), None, 0.0, "the reply holds no action lines"))
    return steps


def plan_with(
    complete: Complete, ctx: PlannerContext, max_steps: int, max_new_tokens: int, few_shot: bool = True
) -> list[Candidate]:
    replies = complete(program_prompt(ctx, max_steps, few_shot), 1, max_new_tokens, None)
    if not replies:
        return [Candidate("", None, 0.0, "the backend returned no reply")]
    return plan_from_reply(replies[0], ctx.observation.known(), max_steps)


def action_line_end(text: str, known: dict[int, str]) -> int | None:
    """Character offset of the end of the first line of `text` that holds an action (None: no line does).
    Backends with token scores sum log-probabilities only up to there, so that what a model writes after
    its action does not change the action's probability."""
    pos = 0
    for line in text.splitlines(keepends=True):
        if line.strip():
            try:
                extract_action(line, known)
                return pos + len(line.rstrip("\r\n"))
            except ActionParseError:
                pass
        pos += len(line)
    return None


__all__ = [
    "TEMPLATES",
    "Prompt",
    "Reply",
    "Complete",
    "general_prompt",
    "reasoner_prompt",
    "subtask_planner_prompt",
    "replanning_prompt",
    "program_prompt",
    "step_prompt",
    "parse_subtask",
    "prompt_form",
    "candidates_from_replies",
    "propose_with",
    "plan_with",
    "plan_from_reply",
    "action_line_end",
    "observed_subgoals",
]
