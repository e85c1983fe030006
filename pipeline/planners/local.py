"""The `local` planner: a small GPT-2 trained from scratch on the train split's expert steps.

No pretrained generative model can be had offline, so this is the LID-style "fine-tuned LM
policy": it reads the same text rendering as the critics (pipeline.text.render_state) and
writes the next action in short form (`putin plate(1001) sink(231)`). Candidates come from
beam search with their summed log-probabilities; greedy beam search is deterministic.
A policy that cannot read feedback still honours it in the one way it can: actions named in
the rejection feedback are excluded from the candidates of that step.
Node ids reach the policy renumbered by order of first mention (`anonymize_ids`), so that an id
is a pointer within the prompt and not a fact about one apartment.
"""

from __future__ import annotations

import json
import math
import random
import re
import time
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import torch
from tokenizers import Tokenizer, models, pre_tokenizers
from transformers import GPT2Config, GPT2LMHeadModel, LogitsProcessor, LogitsProcessorList, PreTrainedTokenizerFast

from pipeline.env.actions import ARITY, Action
from pipeline.env.parser import ActionParseError, extract_action, parse_action
from pipeline.planners.base import Candidate, PlannerContext, PlannerUsage
from pipeline.planners.beam import GrammarTable, grounded_beam_search
from pipeline.reproducibility import reproducible_torch
from pipeline.stop import DONE
from pipeline.text import HISTORY_SHOWN, RENDERING_VERSION, check_rendering, render_state, render_visited, short_action

SEP = " => "
SPECIALS = ["[PAD]", "[UNK]", "[BOS]", "[EOS]"]
META_FILE = "planner_meta.json"


class CheckpointError(RuntimeError):
    pass


MAX_ID_TOKEN = 1000  # every number below this is one token (ids are renumbered by first mention, see anonymize_ids)


def build_tokenizer(texts: list[str], base: PreTrainedTokenizerFast | None = None) -> PreTrainedTokenizerFast:
    """Word-level vocabulary: the names and verbs of the training texts, and every id 0..MAX_ID_TOKEN-1
    as one token, so that writing an id is copying one token from the prompt (ids of held-out
    apartments included) instead of spelling it digit by digit. With `base`, its vocabulary keeps its ids and
    the texts' new words come after it (a warm start's embeddings stay where they were)."""
    pre = pre_tokenizers.Whitespace()
    words = dict.fromkeys(w for t in texts for w, _ in pre.pre_tokenize_str(t) if not w.isdigit())
    if base is None:
        vocab = {w: i for i, w in enumerate([*SPECIALS, *(str(n) for n in range(MAX_ID_TOKEN)), *words])}
    else:
        vocab = base.get_vocab()
        new, first = [w for w in words if w not in vocab], len(vocab)
        vocab.update((w, first + i) for i, w in enumerate(new))
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = pre
    return PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token="[PAD]", unk_token="[UNK]", bos_token="[BOS]", eos_token="[EOS]"
    )


def detokenize(tokens: list[str]) -> str:
    text = " ".join(t for t in tokens if t not in SPECIALS)
    text = re.sub(r"(?<=\d) (?=\d)", "", text)
    return re.sub(r" ?\( ?(\d+) ?\) ?", r"(\1) ", text).strip()


@dataclass
class TrainExample:
    prompt: str
    target: str


@dataclass(frozen=True)
class PromptFormat:
    """How much memory the policy's prompt carries; stored with the checkpoint, so that online prompts render as
    in training."""

    history_shown: int | None = HISTORY_SHOWN  # None: the whole history
    visited_rooms: bool = False

    @staticmethod
    def from_params(params) -> "PromptFormat":
        return PromptFormat(params.history_shown, params.visited_rooms)


def prompt_text(ctx: PlannerContext, fmt: PromptFormat = PromptFormat()) -> str:
    text = render_state(ctx.goal_text, ctx.observation, ctx.history, ctx.goal_classes, history_shown=fmt.history_shown)
    if fmt.visited_rooms:
        text += " | " + render_visited(ctx.observation, ctx.history)
    return text + SEP


# renumbered, since a real id names other objects in held-out apartments than in train ones (docs/deviations.md)
ID_SCHEME = "ids-by-first-mention-v1"  # stored with the checkpoint; a policy trained on real ids is refused
_ID = re.compile(r"\((\d+)\)")


def anonymize_ids(text: str) -> tuple[str, dict[int, int]]:
    """Every `(id)` renumbered by order of first mention (the goal's targets come first), and the real id
    of each number. The same scene under other ids reads the same."""
    number: dict[int, int] = {}
    out = _ID.sub(lambda m: f"({number.setdefault(int(m.group(1)), len(number))})", text)
    return out, {n: i for i, n in number.items()}


def restore_ids(text: str, real: dict[int, int]) -> str:
    """The inverse of `anonymize_ids` on the policy's output (a number not in the prompt is left as written)."""
    return _ID.sub(lambda m: f"({real.get(int(m.group(1)), int(m.group(1)))})", text)


def policy_prompt(ctx: PlannerContext, fmt: PromptFormat = PromptFormat()) -> tuple[str, dict[int, int]]:
    return anonymize_ids(prompt_text(ctx, fmt))


def training_example(ctx: PlannerContext, target: Action | None, fmt: PromptFormat) -> TrainExample:
    """(prompt, next action) as the policy reads and writes it; target None is the stop word."""
    text, _ = anonymize_ids(prompt_text(ctx, fmt) + (short_action(target) if target is not None else DONE))
    prompt, _, target_text = text.rpartition(SEP)
    return TrainExample(prompt + SEP, target_text)


def _encode(tokenizer, ex: TrainExample, max_length: int) -> dict:
    p = tokenizer(ex.prompt, add_special_tokens=False)["input_ids"]
    t = tokenizer(ex.target, add_special_tokens=False)["input_ids"] + [tokenizer.eos_token_id]
    p = p[-(max_length - len(t)) :]  # keep the end of the prompt (history, see-list tail) if too long
    ids = p + t
    return {"input_ids": ids, "labels": [-100] * len(p) + t}


def _collate(batch, pad_id):
    n = max(len(b["input_ids"]) for b in batch)
    ids = torch.full((len(batch), n), pad_id)
    labels = torch.full((len(batch), n), -100)
    mask = torch.zeros((len(batch), n), dtype=torch.long)
    for i, b in enumerate(batch):
        k = len(b["input_ids"])
        ids[i, :k], labels[i, :k], mask[i, :k] = torch.tensor(b["input_ids"]), torch.tensor(b["labels"]), 1
    return {"input_ids": ids, "labels": labels, "attention_mask": mask}


def length_bucket_batches(lengths: list[int], batch_size: int, seed: int, pool_batches: int = 8) -> list[list[int]]:
    """Batches of examples of about one length, in random order: shuffle, cut into pools of `pool_batches`
    batches, sort each pool by length and cut it into batches, then shuffle the batches. Every batch is full
    but the last one."""
    rng = random.Random(seed)
    order = rng.sample(range(len(lengths)), len(lengths))
    pool = pool_batches * batch_size
    batches = []
    for start in range(0, len(order), pool):
        chunk = sorted(order[start : start + pool], key=lambda i: lengths[i])
        batches += [chunk[k : k + batch_size] for k in range(0, len(chunk), batch_size)]
    partial = [b for b in batches if len(b) < batch_size]
    full = [b for b in batches if len(b) == batch_size]
    rng.shuffle(full)
    return full + partial


class LengthBucketSampler(torch.utils.data.Sampler):
    """`length_bucket_batches` as a flat index order for a DataLoader of `batch_size`: a new draw each epoch."""

    def __init__(self, lengths: list[int], batch_size: int, seed: int):
        self.lengths, self.batch_size, self.seed, self.epoch = lengths, batch_size, seed, 0

    def __len__(self) -> int:
        return len(self.lengths)

    def __iter__(self):
        batches = length_bucket_batches(self.lengths, self.batch_size, self.seed + self.epoch)
        self.epoch += 1
        return iter([i for b in batches for i in b])


def target_loss(model, batch: dict) -> torch.Tensor:
    """Mean cross-entropy of the target tokens (transformers' causal-LM loss), with the output layer computed only
    where a target token is predicted: the prompt's positions have no loss."""
    hidden = model.transformer(
        input_ids=batch["input_ids"], attention_mask=batch["attention_mask"], use_cache=False
    ).last_hidden_state
    labels = batch["labels"][:, 1:]
    at = labels != -100
    logits = model.lm_head(hidden[:, :-1][at]).float()
    return torch.nn.functional.cross_entropy(logits, labels[at])


def train_local_planner(
    train: list[TrainExample],
    val: list[TrainExample],
    params,
    out_dir: str | Path,
    *,
    init_from: str | Path | None = None,
    epochs: float | None = None,
    new_words: bool = False,
) -> dict:
    """Train a GPT-2 with transformers' Trainer (from a config, or on from the checkpoint in `init_from`, whose
    tokenizer is kept, grown by the training texts' words it lacks with `new_words`); save model, tokenizer and
    meta to out_dir. The same inputs and packages give the same checkpoint bytes on any machine with the same
    CPU kernels."""
    with reproducible_torch():
        return _train_local_planner(train, val, params, Path(out_dir), init_from, epochs or params.epochs, new_words)


def _train_local_planner(
    train: list[TrainExample], val: list[TrainExample], params, out_dir: Path, init_from, epochs: float, new_words
) -> dict:
    from datasets import Dataset
    from transformers import Trainer, TrainingArguments, set_seed

    set_seed(params.seed)
    if init_from is not None:
        tokenizer = PreTrainedTokenizerFast.from_pretrained(init_from, local_files_only=True)
        model = GPT2LMHeadModel.from_pretrained(init_from, local_files_only=True)
        if new_words:
            tokenizer = build_tokenizer([e.prompt + " " + e.target for e in train], base=tokenizer)
            model.resize_token_embeddings(len(tokenizer))
    else:
        tokenizer = build_tokenizer([e.prompt + " " + e.target for e in train])
        model = GPT2LMHeadModel(_gpt2_config(params, tokenizer))
    enc = lambda exs: Dataset.from_list([_encode(tokenizer, e, params.max_length) for e in exs])  # noqa: E731
    train_ds, val_ds = enc(train), enc(val)
    args = TrainingArguments(
        output_dir=str(out_dir / "trainer"),
        per_device_train_batch_size=params.batch_size,
        per_device_eval_batch_size=params.batch_size,
        train_sampling_strategy="random",
        learning_rate=params.learning_rate,
        num_train_epochs=epochs,
        warmup_steps=0.05,
        weight_decay=0.01,
        lr_scheduler_type="cosine",
        eval_strategy="epoch",
        save_strategy="no",
        logging_steps=50,
        report_to=[],
        seed=params.seed,
        use_cpu=not torch.cuda.is_available(),
        dataloader_num_workers=0,
        disable_tqdm=False,
        prediction_loss_only=True,  # evaluation needs the loss only, not the logits
    )

    class TargetLossTrainer(Trainer):
        def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
            loss = target_loss(model, inputs)
            return (loss, {"loss": loss}) if return_outputs else loss

        def _get_train_sampler(self, train_dataset=None):
            if not params.batches_by_length:
                return super()._get_train_sampler(train_dataset)
            lengths = [len(ids) for ids in (train_dataset or self.train_dataset)["input_ids"]]
            return LengthBucketSampler(lengths, params.batch_size, params.seed)

    trainer = TargetLossTrainer(
        model=model,
        args=args,
        train_dataset=train_ds,
        eval_dataset=val_ds,
        data_collator=lambda b: _collate(b, tokenizer.pad_token_id),
    )
    start = time.perf_counter()
    trainer.train()
    seconds = time.perf_counter() - start
    val_loss = float(trainer.evaluate()["eval_loss"]) if len(val_ds) else float("nan")
    model.save_pretrained(out_dir)
    tokenizer.save_pretrained(out_dir)
    meta = {
        "rendering": RENDERING_VERSION,
        "ids": ID_SCHEME,
        **({"prompt": asdict(PromptFormat.from_params(params))} if hasattr(params, "history_shown") else {}),
        "train_examples": len(train),
        "val_examples": len(val),
        "epochs": epochs,
        "warm_start": init_from is not None,
        "val_loss": round(val_loss, 4),
        "parameters": model.num_parameters(),
        "torch_threads": torch.get_num_threads(),
        "torch_version": torch.__version__,
        "config": params.model_dump(),
    }
    (out_dir / META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    import shutil

    shutil.rmtree(out_dir / "trainer", ignore_errors=True)
    # the wall time is a fact of this run, not of the model: it stays out of the checkpoint, whose bytes DVC hashes
    return {**meta, "train_seconds": round(seconds, 1)}


def _gpt2_config(params, tokenizer) -> GPT2Config:
    return GPT2Config(
        vocab_size=len(tokenizer),
        n_positions=params.max_length,
        n_layer=params.n_layer,
        n_head=params.n_head,
        n_embd=params.n_embd,
        activation_function="gelu_pytorch_tanh",  # GPT-2's gelu_new in one fused op, not five tensor ops
        resid_pdrop=params.dropout,
        embd_pdrop=params.dropout,
        attn_pdrop=params.dropout,
        bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
    )


def ground(action: Action, known: dict[int, str]) -> Action:
    """Take each argument's name from the observation by its id: the id is the more reliable of the two tokens
    the policy writes."""
    return Action(action.verb, tuple((known.get(i, n), i) for n, i in action.args))


class GroundedActionLogitsProcessor(LogitsProcessor):
    """Decoding restricted to well-formed actions over the objects the prompt shows.

    An action is `verb name ( id ) [name ( id )]`: the first token is a verb or `done`, each argument
    is a name from the prompt followed by an id the prompt gives that name, and end-of-action comes
    only once the verb has all its arguments. The policy still chooses the verb and which object;
    what it no longer has to learn is copying the id token that follows a name in a 200-token prompt
    (held-out apartments have ids never seen in training; docs/deviations.md, "Planner").
    Beam search sums log-probabilities and so prefers short sequences: the arity rule keeps it from ending an
    action before its last argument.
    """

    def __init__(
        self,
        tokenizer,
        prompts: list[list[int]],
        prompt_len: int,
        visible: list[set[int]] | None = None,
        allow_stop: bool = True,
    ):
        vocab = tokenizer.get_vocab()
        self.id_of = {i: int(t) for t, i in vocab.items() if t.isdigit()}
        self.eos = tokenizer.eos_token_id
        self.open, self.close = vocab["("], vocab[")"]
        # in the prompt an id may be closed by `)[` or `)]` (the pre-tokenizer keeps punctuation runs together)
        self.closers = {i for t, i in vocab.items() if t.startswith(")")}
        self.arity = {vocab[v.lower()]: n for v, n in ARITY.items() if v.lower() in vocab}
        self.done = vocab.get(DONE)
        self.first = self.first_tokens(allow_stop)
        self.prompt_len = prompt_len
        # per prompt: name token -> id tokens (only ids the agent can see now, when `visible` is given:
        # the goal names its targets by id wherever they are, and the expert walks to a room first)
        self.objects = [self.objects_in(p, visible[k] if visible else None) for k, p in enumerate(prompts)]

    def first_tokens(self, allow_stop: bool) -> list[int]:
        """The tokens an action may start with: a verb, and `done` where the stop may be offered."""
        return sorted(set(self.arity) | ({self.done} if allow_stop and self.done is not None else set()))

    def objects_in(self, ids: list[int], visible: set[int] | None) -> dict[int, list[int]]:
        """Per name token of the prompt `ids`, the id tokens it is written with (those in `visible`, if given)."""
        out: dict[int, set[int]] = {}
        for i in range(len(ids) - 3):
            if (
                ids[i + 1] == self.open
                and ids[i + 3] in self.closers
                and ids[i] not in self.closers
                and ids[i] != self.open
            ):
                if visible is None or self.id_of.get(ids[i + 2]) in visible:
                    out.setdefault(ids[i], set()).add(ids[i + 2])
        return {k: sorted(v) for k, v in out.items()}

    def state(self, gen: list[int]) -> str | tuple[str, int]:
        """Where the generated tokens `gen` are in the grammar: "first", "end", "open", "close", "names" (an
        argument's name comes next) or ("ids", name) (an id of that name comes next)."""
        if not gen:
            return "first"
        if gen[0] == self.done or gen[0] not in self.arity:
            return "end"
        rest = gen[1:]
        if rest and rest[-1] == self.eos:
            return "end"
        k = len(rest) % 4  # an argument is 4 tokens: name ( id )
        if k == 0:  # between arguments
            return "end" if len(rest) // 4 >= self.arity[gen[0]] else "names"
        if k == 1:
            return "open"
        if k == 2:
            return ("ids", rest[-2])
        return "close"

    def allowed(self, gen: list[int], objects: dict[int, list[int]]) -> list[int]:
        """Tokens that may come next after the generated tokens `gen`."""
        state = self.state(gen)
        if isinstance(state, tuple):
            return objects.get(state[1], [self.eos])
        fixed = {"first": self.first, "end": [self.eos], "open": [self.open], "close": [self.close]}
        return fixed[state] if state in fixed else (list(objects) or [self.eos])

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        per_prompt = max(1, input_ids.shape[0] // len(self.objects))  # beams of one prompt are adjacent
        mask = torch.full_like(scores, float("-inf"))
        for row in range(input_ids.shape[0]):
            gen = input_ids[row, self.prompt_len :].tolist()
            mask[row, self.allowed(gen, self.objects[min(row // per_prompt, len(self.objects) - 1)])] = 0.0
        return scores + mask


def _rejected_actions(ctx: PlannerContext) -> set[str]:
    out = set()
    for f in ctx.feedback:
        try:
            out.add(short_action(extract_action(f)))
        except ActionParseError:
            pass
    return out


def read_checkpoint_meta(model_dir: Path, missing: str) -> dict:
    """A trained GPT-2's meta, its text rendering checked against this code's; `missing`: what to say without one."""
    meta_path = model_dir / META_FILE
    if not meta_path.is_file():
        raise CheckpointError(f"{meta_path}: {missing}")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{meta_path}: corrupt ({e})") from None
    check_rendering(meta.get("rendering"), str(model_dir))
    return meta


def load_checkpoint(model_dir: Path, what: str) -> tuple[PreTrainedTokenizerFast, GPT2LMHeadModel]:
    """Tokenizer and model (in inference mode) of a trained GPT-2; a damaged file is a CheckpointError naming it."""
    try:
        tokenizer = PreTrainedTokenizerFast.from_pretrained(model_dir, local_files_only=True)
        return tokenizer, GPT2LMHeadModel.from_pretrained(model_dir, local_files_only=True).eval()
    except Exception as e:  # safetensors / json errors for damaged files
        raise CheckpointError(f"{model_dir}: cannot load {what} ({type(e).__name__}: {e})") from None


class LocalPlanner:
    name = "local"

    def __init__(self, model_dir: str | Path, num_beams: int = 4, max_new_tokens: int = 24, threads: int | None = None):
        model_dir = Path(model_dir)
        meta = read_checkpoint_meta(
            model_dir, "planner checkpoint metadata not found (train it: `dvc repro train_planner`)"
        )
        if meta.get("ids") != ID_SCHEME:
            raise CheckpointError(
                f"{model_dir / META_FILE}: trained on node ids {meta.get('ids', 'as in the scene')!r}, this code "
                f"writes {ID_SCHEME!r} (retrain it: `dvc repro train_planner`)"
            )
        self.tokenizer, self.model = load_checkpoint(model_dir, "the planner checkpoint")
        if threads:
            torch.set_num_threads(threads)
        self.meta = meta
        prompt = meta.get("prompt", {})
        self.prompt_format = PromptFormat(
            prompt.get("history_shown", HISTORY_SHOWN), prompt.get("visited_rooms", False)
        )
        self.num_beams = num_beams
        self.max_new_tokens = max_new_tokens
        self.usage = PlannerUsage()
        self._beams = lru_cache(maxsize=4096)(self._beam_search)
        self._grammar = GroundedActionLogitsProcessor(self.tokenizer, [], 0)  # the vocabulary's part, built once

    def _beam_search(
        self, prompt: str, k: int, visible: frozenset[int], reference: bool = False, allow_stop: bool = True
    ):
        """The k beams of `prompt` as (text, summed log-prob), best first; without `allow_stop` no beam starts with
        the stop word. `reference`: the same search by transformers' `generate` (slower; kept to check
        `grounded_beam_search` against)."""
        ids = self.tokenizer(prompt, add_special_tokens=False, return_tensors="pt")["input_ids"]
        ids = ids[:, -(self.model.config.n_positions - self.max_new_tokens) :]
        with torch.no_grad():
            if reference:
                grammar = GroundedActionLogitsProcessor(
                    self.tokenizer, ids.tolist(), ids.shape[1], [set(visible)], allow_stop
                )
                beams = self._generate(ids, k, grammar)
            else:
                objects = self._grammar.objects_in(ids[0].tolist(), set(visible))
                table = GrammarTable(self._grammar, objects, self.model.config.vocab_size, allow_stop)
                beams = grounded_beam_search(
                    self.model, ids, k, table, self.max_new_tokens, self.tokenizer.pad_token_id
                )
        return tuple((detokenize(self.tokenizer.convert_ids_to_tokens(seq)), score) for seq, score in beams)

    def _generate(self, ids: torch.Tensor, k: int, grammar) -> list[tuple[list[int], float]]:
        cache = self.model(ids[:, :-1], use_cache=True).cache  # the prompt once, each beam starts from its cache
        cache.batch_repeat_interleave(k)
        out = self.model.generate(
            ids,
            attention_mask=torch.ones_like(ids),
            cache=cache,
            max_new_tokens=self.max_new_tokens,
            num_beams=k,
            num_return_sequences=k,
            do_sample=False,
            length_penalty=0.0,
            early_stopping=True,
            output_scores=True,
            return_dict_in_generate=True,
            logits_processor=LogitsProcessorList([grammar]),
            eos_token_id=self.tokenizer.eos_token_id,
            pad_token_id=self.tokenizer.pad_token_id,
        )
        n_in = ids.shape[1]
        return [(seq[n_in:].tolist(), float(score)) for seq, score in zip(out.sequences, out.sequences_scores)]

    def propose(self, ctx: PlannerContext, n: int = 1) -> list[Candidate]:
        rejected = _rejected_actions(ctx)
        k = 2 * max(n, self.num_beams) + len(rejected)  # grounding merges beams that differ only in a name
        start = time.perf_counter()
        known = ctx.observation.known()
        prompt, real = policy_prompt(ctx, self.prompt_format)
        visible = frozenset(n for n, i in real.items() if i in known)
        beams = self._beams(prompt, k, visible, allow_stop=ctx.allow_stop)
        self.usage.add(0, 0, time.perf_counter() - start)
        out, seen = [], set()
        for text, logprob in beams:
            text = restore_ids(text, real)
            if text == DONE:  # the policy says the task is finished
                if DONE not in seen:
                    seen.add(DONE)
                    out.append(Candidate(text, None, logprob, "stop"))
                continue
            try:
                action = ground(parse_action(text, known), known)
                key = short_action(action)
                text = key
            except ActionParseError as e:
                action, key = None, text
                err = str(e)
            else:
                err = None
            if key in rejected or key in seen:
                continue
            seen.add(key)
            out.append(Candidate(text, action, logprob if math.isfinite(logprob) else -1e9, err))
        return out[:n]

    def propose_batch(self, ctxs: list[PlannerContext]) -> list[Candidate]:
        """Greedy top-1 proposals for many contexts in one left-padded generate call (throughput)."""
        limit = self.model.config.n_positions - self.max_new_tokens
        prompts = [policy_prompt(c, self.prompt_format) for c in ctxs]
        enc = [self.tokenizer(p, add_special_tokens=False)["input_ids"][-limit:] for p, _ in prompts]
        known = [c.observation.known() for c in ctxs]
        visible = [{n for n, i in real.items() if i in k} for k, (_, real) in zip(known, prompts)]
        width = max(len(e) for e in enc)
        pad = self.tokenizer.pad_token_id
        ids = torch.tensor([[pad] * (width - len(e)) + e for e in enc])
        mask = torch.tensor([[0] * (width - len(e)) + [1] * len(e) for e in enc])
        start = time.perf_counter()
        with torch.no_grad():
            out = self.model.generate(
                ids,
                attention_mask=mask,
                max_new_tokens=self.max_new_tokens,
                do_sample=False,
                logits_processor=LogitsProcessorList(
                    [GroundedActionLogitsProcessor(self.tokenizer, enc, width, visible)]
                ),
                eos_token_id=self.tokenizer.eos_token_id,
                pad_token_id=pad,
            )
        self.usage.add(0, 0, time.perf_counter() - start)
        result = []
        for k, (_, real), seq in zip(known, prompts, out[:, width:]):
            text = restore_ids(detokenize(self.tokenizer.convert_ids_to_tokens(seq.tolist())), real)
            try:
                action = ground(parse_action(text, k), k)
                result.append(Candidate(short_action(action), action))
            except ActionParseError as e:
                result.append(Candidate(text, None, 0.0, "stop" if text == DONE else str(e)))
        return result

    def propose_plan(self, ctx: PlannerContext, max_steps: int) -> list[Candidate]:
        """Open-loop program: greedy next actions, each assumed to execute (the observation is not updated)."""
        plan, history = [], list(ctx.history)
        for _ in range(max_steps):
            step_ctx = PlannerContext(ctx.goal, ctx.goal_text, ctx.observation, history, [], ctx.goal_classes)
            cands = self.propose(step_ctx, 1)
            if not cands or cands[0].action is None:  # done, or text that is no action
                break
            plan.append(cands[0])
            history.append(short_action(cands[0].action))
            if cands[0].action.verb == "STANDUP" or len(history) > 1 and history[-1] == history[-2]:
                break
        return plan


def demonstrations(episodes, fmt: PromptFormat, max_examples: int | None = None) -> list[TrainExample]:
    """(prompt, next expert action) for every step of every expert plan, plus `done` at the end, rendered in
    `fmt`: the `PromptFormat.from_params` of the params the planner trains with (they go into its meta)."""
    from pipeline.tasks.replay import expert_steps

    out = [
        training_example(
            PlannerContext(ep.goal, ep.goal_text, step.observation, step.history, [], ep.goal_classes()),
            step.action,
            fmt,
        )
        for ep in episodes
        for step in expert_steps(ep)
    ]
    if max_examples is not None and len(out) > max_examples:
        import random

        out = random.Random(0).sample(out, max_examples)
    return out
