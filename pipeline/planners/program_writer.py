"""The program writer of the `local` backend: a small GPT-2, trained from scratch on the train split, that writes
a whole plan at once for the open-loop methods (ProgPrompt, Tree-Planner).

It reads what ProgPrompt's prompt gives an LLM: the goal, the classes of every object in the apartment
(`objects = [...]`) and the first observation. It writes the expert's plan as ProgPrompt's programs name things,
by class and without ids (`walk fork ; grab fork ; walk kitchen_counter ; putback fork kitchen_counter`);
`pipeline.agents.program_executor` grounds each line when it runs, as ProgPrompt's executor does.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import torch
from transformers import LogitsProcessor, LogitsProcessorList

from pipeline.env.actions import ARITY, PAPER_PRIMITIVES, Action
from pipeline.env.observation import Observation
from pipeline.env.parser import parse_action
from pipeline.planners.local import (
    META_FILE,
    SEP,
    CheckpointError,
    TrainExample,
    anonymize_ids,
    detokenize,
    load_checkpoint,
    read_checkpoint_meta,
    train_local_planner,
)
from pipeline.text import render_state

LINE_SEP = " ; "
KIND = "program_writer"  # in the checkpoint's meta, so that a step policy's checkpoint is refused here
_CLASS = re.compile(r"[a-z][a-z0-9_]*\Z")


class ProgramLineError(ValueError):
    """A line of a written program that is not `verb class [class]` with a VirtualHome verb and its arity."""


@dataclass(frozen=True)
class ProgramLine:
    verb: str  # upper-case VirtualHome action name
    classes: tuple[str, ...]

    def text(self) -> str:
        return " ".join([self.verb.lower(), *self.classes])


def program_line(action: Action) -> ProgramLine:
    return ProgramLine(action.verb, tuple(name for name, _ in action.args))


def parse_line(text: str) -> ProgramLine:
    words = text.split()
    if not words:
        raise ProgramLineError("empty line")
    verb = words[0].upper()
    if verb not in ARITY:
        raise ProgramLineError(f"unknown verb {words[0]!r} in {text[:80]!r}")
    if len(words) - 1 != ARITY[verb]:
        raise ProgramLineError(f"{words[0]} takes {ARITY[verb]} object(s), got {len(words) - 1} in {text[:80]!r}")
    bad = [w for w in words[1:] if not _CLASS.match(w)]
    if bad:
        raise ProgramLineError(f"{bad[0][:40]!r} is not a class name in {text[:80]!r}")
    return ProgramLine(verb, tuple(words[1:]))


def split_program(text: str) -> list[str]:
    """The lines of a written program, as written (parsing and grounding happen when a line runs)."""
    return [line.strip() for line in text.split(LINE_SEP.strip()) if line.strip()]


def apartment_objects(state) -> list[str]:
    """The class of every object in the apartment, once each, sorted: ProgPrompt's `objects = [...]`."""
    return sorted({n.class_name for n in state.get_nodes() if n.class_name != "character"})


def writer_prompt(
    goal_text: str, observation: Observation, goal_classes: set[str], objects: list[str], history=()
) -> str:
    """The observation (the goal first, as the step policy reads it), the objects, and the task again last,
    where ProgPrompt's prompt ends with the task's `def` line; `history`: what was done before it."""
    text = render_state(goal_text, observation, list(history), goal_classes) + " | objects: " + " ".join(objects)
    return anonymize_ids(text + " | task: " + goal_text)[0] + SEP


class ProgramGrammar(LogitsProcessor):
    """Each line one of the paper's verbs followed by as many of the apartment's classes as it takes, lines joined
    by ';' (the step policy's decoding is held to its grammar the same way), and ProgPrompt's frequency penalty:
    each token's logit lowered by `frequency_penalty` times its count in the program so far."""

    def __init__(self, tokenizer, objects: list[str], n_prompt: int, frequency_penalty: float = 0.0, size=None):
        vocab = tokenizer.get_vocab()
        size = size or len(tokenizer)
        self.arity = {vocab[v.lower()]: ARITY[v] for v in PAPER_PRIMITIVES if v.lower() in vocab}
        self.sep, self.eos = vocab[LINE_SEP.strip()], tokenizer.eos_token_id
        self.n_prompt, self.penalty = n_prompt, frequency_penalty

        def mask(ids) -> torch.Tensor:
            m = torch.zeros(size, dtype=torch.bool)
            m[list(ids)] = True
            return m

        self.verbs = mask(self.arity)
        self.classes = mask(vocab[c] for c in objects if c in vocab)
        self.end = mask((self.sep, self.eos))

    def allowed(self, program: list[int]) -> torch.Tensor:
        line = program[len(program) - program[::-1].index(self.sep) :] if self.sep in program else program
        if not line:
            return self.verbs
        return self.classes if len(line) - 1 < self.arity.get(line[0], 0) else self.end

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        for row in range(input_ids.shape[0]):
            program = input_ids[row, self.n_prompt :].tolist()
            if self.penalty and program:
                counts = torch.bincount(torch.tensor(program), minlength=scores.shape[1])
                scores[row] -= self.penalty * counts.to(scores.dtype)
            scores[row, ~self.allowed(program)] = -float("inf")
        return scores


def expert_program(episode, obs: Observation, start: int = 0) -> list[str]:
    """The expert's plan from its step `start` on, by class and without its walks into rooms (`obs`: any
    observation of the apartment, for its rooms): the expert walks into the room where it knows an object lies,
    which the writer cannot know, and a walk to an object by class reaches it from any room."""
    rooms = {i for _, i in obs.rooms}
    actions = [parse_action(line) for line in episode.expert_plan[start:]]
    return [program_line(a).text() for a in actions if not (a.verb == "WALK" and a.ids[0] in rooms)]


def program_examples(episode) -> list[TrainExample]:
    """One example per state of the expert's plan: from there, the rest of its program (the first is
    `program_example`'s)."""
    from pipeline.tasks.replay import expert_steps

    env, obs0 = episode.make_env()
    objects = apartment_objects(env.state)
    out = []
    for step in expert_steps(episode, include_final=False):
        rest = LINE_SEP.join(expert_program(episode, obs0, step.t))
        prompt = writer_prompt(episode.goal_text, step.observation, episode.goal_classes(), objects, step.history)
        out.append(TrainExample(prompt, rest))
    return [e for e in out if e.target]


def program_example(episode) -> TrainExample:
    """(prompt, the expert's program) for one episode, from its first observation."""
    env, obs = episode.make_env()
    target = LINE_SEP.join(expert_program(episode, obs))
    prompt = writer_prompt(episode.goal_text, obs, episode.goal_classes(), apartment_objects(env.state))
    return TrainExample(prompt, target)


def train_program_writer(
    train: list[TrainExample], val: list[TrainExample], params, out_dir: str | Path, init_from: str | Path | None = None
) -> dict:
    """The step policy's trainer (`train_local_planner`) on whole programs, from scratch or on from the step
    policy's checkpoint `init_from` (its size kept, its vocabulary grown by the words it lacks, such as the
    classes it never saw); the meta says what it is."""
    meta = train_local_planner(train, val, params, out_dir, init_from=init_from, new_words=True)
    meta_path = Path(out_dir) / META_FILE
    stored = json.loads(meta_path.read_text())
    stored.update(kind=KIND, max_new_tokens=params.max_new_tokens, frequency_penalty=params.frequency_penalty)
    meta_path.write_text(json.dumps(stored, indent=2) + "\n")
    return {**meta, "kind": KIND}


class ProgramWriter:
    """Writes programs with a trained checkpoint: greedy (ProgPrompt) or sampled (Tree-Planner's plan sampling)."""

    def __init__(self, model_dir: str | Path):
        model_dir = Path(model_dir)
        meta = read_checkpoint_meta(model_dir, "no program writer here (train it: `dvc repro train_program_writer`)")
        if meta.get("kind") != KIND:
            kind = meta.get("kind", "step policy")
            raise CheckpointError(f"{model_dir}: a {kind!r} checkpoint, not a program writer")
        self.tokenizer, self.model = load_checkpoint(model_dir, "the program writer")
        self.meta = meta
        self.max_new_tokens = int(meta["max_new_tokens"])
        self.frequency_penalty = float(meta["frequency_penalty"])

    def write(
        self,
        goal_text: str,
        observation: Observation,
        goal_classes: set[str],
        objects: list[str],
        *,
        n: int = 1,
        temperature: float | None = None,
        top_p: float = 1.0,
        seed: int = 0,
    ) -> list[list[str]]:
        """`n` programs as lists of lines; `temperature` None: the greedy program (n must be 1), else sampled
        with that temperature and nucleus `top_p`, seeded, so the same call gives the same programs."""
        if temperature is None and n != 1:
            raise ValueError("a greedy program is one program; give a temperature to sample several")
        prompt = writer_prompt(goal_text, observation, goal_classes, objects)
        ids = self.tokenizer(prompt, add_special_tokens=False, return_tensors="pt")["input_ids"]
        ids = ids[:, -(self.model.config.n_positions - self.max_new_tokens) :]
        sampling = {} if temperature is None else {"temperature": temperature, "top_p": top_p}
        grammar = ProgramGrammar(
            self.tokenizer, objects, ids.shape[1], self.frequency_penalty, self.model.config.vocab_size
        )
        with torch.no_grad(), torch.random.fork_rng():
            torch.manual_seed(seed)
            out = self.model.generate(
                ids,
                attention_mask=torch.ones_like(ids),
                max_new_tokens=self.max_new_tokens,
                num_return_sequences=n,
                do_sample=temperature is not None,
                logits_processor=LogitsProcessorList([grammar]),
                eos_token_id=self.tokenizer.eos_token_id,
                pad_token_id=self.tokenizer.pad_token_id,
                **sampling,
            )
        texts = [detokenize(self.tokenizer.convert_ids_to_tokens(seq[ids.shape[1] :].tolist())) for seq in out]
        return [split_program(t) for t in texts]
