"""Beam search over the grounded action grammar, at the cost of the model's arithmetic.

It makes the same choices as transformers' `generate(num_beams=k, num_return_sequences=k, length_penalty=0.0,
early_stopping=True)` with `GroundedActionLogitsProcessor` (the same top-2k selection, the same finished-beam
merge, the same stopping rule, tensor for tensor, so ties break alike), with three differences in how the work is
done: the prompt is run once for all beams; the grammar's mask is one gather from a table of its states; a
token the grammar forces on every running beam (`(` after a name, `)` after an id) is fed to the model together
with the token before it, so that it costs no model call of its own; and the keys and values live in one buffer
per layer sized for the whole search (`BeamCacheLayer`), so a step neither concatenates nor copies the prompt's.
"""

from __future__ import annotations

import torch
from transformers.cache_utils import Cache, DynamicLayer

NEG = -1.0e9  # transformers' "very large negative" for unused beams and finished ones


class GrammarTable:
    """`GroundedActionLogitsProcessor.allowed` for one prompt as rows of a mask table: each grammar state (first
    token, end only, `(`, `)`, a name, the ids of each name) is one row of 0 / -inf over the vocabulary."""

    ROWS = {"first": 0, "end": 1, "open": 2, "close": 3, "names": 4}

    def __init__(self, processor, objects: dict[int, list[int]], vocab_size: int, allow_stop: bool = True):
        self.p = processor
        rows = [
            processor.first_tokens(allow_stop),
            [processor.eos],
            [processor.open],
            [processor.close],
            list(objects) or [processor.eos],
        ]
        self.name_row = {}
        for name, ids in objects.items():
            self.name_row[name] = len(rows)
            rows.append(ids)
        self.table = torch.full((len(rows), vocab_size), float("-inf"))
        for r, allowed in enumerate(rows):
            self.table[r, allowed] = 0.0
        self.single = [allowed[0] if len(allowed) == 1 else None for allowed in rows]

    def state(self, gen: list[int]) -> int:
        """The row of the tokens allowed after `gen` (the processor's grammar state; an unknown name: the end)."""
        state = self.p.state(gen)
        return self.name_row.get(state[1], self.ROWS["end"]) if isinstance(state, tuple) else self.ROWS[state]

    def forced(self, state: int) -> int | None:
        """The one token a state allows, unless it is the end (that beam finishes) or there is a choice."""
        tok = self.single[state]
        return None if tok is None or tok == self.p.eos else tok


class BeamCacheLayer(DynamicLayer):
    """One layer's keys and values for `beams` beams of one prompt, in a buffer of `capacity` positions: a step
    writes in place, and a reorder moves only the generated positions, since every beam shares the prompt's."""

    def __init__(self, prompt_layer: DynamicLayer, beams: int, capacity: int):
        super().__init__()
        keys, values = prompt_layer.keys, prompt_layer.values  # [1, heads, prompt, head_dim]
        self.prompt = self.length = keys.shape[-2]
        shape = (beams, keys.shape[1], capacity, keys.shape[-1])
        self.key_buffer, self.value_buffer = keys.new_empty(shape), values.new_empty(shape)
        self.key_buffer[:, :, : self.prompt] = keys
        self.value_buffer[:, :, : self.prompt] = values
        self.device, self.is_initialized = keys.device, True
        self._views()

    def _views(self) -> None:
        self.keys = self.key_buffer[:, :, : self.length]
        self.values = self.value_buffer[:, :, : self.length]

    def update(self, key_states: torch.Tensor, value_states: torch.Tensor, *args, **kwargs):
        end = self.length + key_states.shape[-2]
        self.key_buffer[:, :, self.length : end] = key_states
        self.value_buffer[:, :, self.length : end] = value_states
        self.length = end
        self._views()
        return self.keys, self.values

    def get_seq_length(self) -> int:
        return self.length

    def crop(self, tokens_to_remove: int) -> None:
        self.length -= abs(tokens_to_remove)
        self._views()

    def reorder_cache(self, beam_idx: torch.LongTensor) -> None:
        start, end = self.prompt, self.length
        if end > start:
            self.key_buffer[:, :, start:end] = self.key_buffer[beam_idx, :, start:end]
            self.value_buffer[:, :, start:end] = self.value_buffer[beam_idx, :, start:end]


def grounded_beam_search(
    model, prompt: torch.Tensor, k: int, grammar: GrammarTable, max_new_tokens: int, pad_id: int | None
) -> list[tuple[list[int], float]]:
    """The k finished beams for `prompt` (shape [1, P]), best first: (generated token ids, summed log-prob)."""
    eos = grammar.p.eos
    n_prompt = prompt.shape[1]
    max_length = n_prompt + max_new_tokens
    keep = 2 * k  # transformers keeps (1 + number of end tokens) x beams candidates per step
    top_mask = torch.cat((torch.ones(k, dtype=torch.bool), torch.zeros(keep - k, dtype=torch.bool)))
    fill = pad_id or eos  # as transformers fills unused positions
    running = torch.full((k, max_length), fill, dtype=torch.int64)
    running[:, :n_prompt] = prompt[0]
    sequences = running.clone()
    running_scores = torch.zeros(k)
    running_scores[1:] = NEG
    beam_scores = torch.full((k,), NEG)
    finished = torch.zeros(k, dtype=torch.bool)
    improvable = True

    out = model(prompt, use_cache=True)
    cache = Cache(layers=[BeamCacheLayer(layer, k, max_length + 1) for layer in out.cache.layers])
    logits = out.logits[:, -1].float().expand(k, -1)
    ahead = None  # logits one token further, when the forced token was fed with the one before it
    cur_len = n_prompt
    while True:
        gen = running[:, n_prompt:cur_len].tolist()
        states = [grammar.state(g) for g in gen]
        log_probs = torch.log_softmax(logits, dim=-1) + grammar.table[states]
        acc = (log_probs + running_scores[:, None]).reshape(1, -1)
        topk_lp, topk_idx = torch.topk(acc, k=keep)
        topk_lp, topk_idx = topk_lp[0], topk_idx[0]
        vocab = log_probs.shape[-1]
        parent_of, token = topk_idx // vocab, topk_idx % vocab
        topk_seqs = running[parent_of]
        topk_seqs[:, cur_len] = token
        hits = (token == eos) | (cur_len + 1 >= max_length)

        run_lp = topk_lp + hits.to(torch.float32) * NEG
        nxt = torch.topk(run_lp, k=k)[1]
        running, running_scores, parent = topk_seqs[nxt], run_lp[nxt], parent_of[nxt]

        just = hits & top_mask
        fin_lp = topk_lp + float(bool(finished.all())) * NEG  # length_penalty 0: no division by the length
        fin_lp = fin_lp + float(not improvable) * NEG
        fin_lp = fin_lp + (~just).to(torch.float32) * NEG
        merged = torch.topk(torch.cat((beam_scores, fin_lp)), k=k)[1]
        sequences = torch.cat((sequences, topk_seqs))[merged]
        beam_scores = torch.cat((beam_scores, fin_lp))[merged]
        finished = torch.cat((finished, just))[merged]

        cur_len += 1
        worst = torch.where(finished, beam_scores.min(), torch.tensor(NEG))
        improvable = improvable and bool((running_scores[0] > worst).any())
        if not (improvable and not bool(finished.all()) and not bool(hits.all())):
            break

        new_tokens = running[:, cur_len - 1]
        if ahead is not None:  # the last step was forced and its token already fed: no model call
            fed = ahead["tokens"][parent]
            if bool((fed == new_tokens).all()):
                cache.reorder_cache(parent)
                logits, ahead = ahead["logits"][parent], None
                continue
            cache.crop(-1)  # a beam took another token than the forced one (only on -inf ties): feed it
            ahead = None
        cache.reorder_cache(parent)
        forced = [grammar.forced(grammar.state(g)) for g in running[:, n_prompt:cur_len].tolist()]
        if all(f is not None for f in forced) and cur_len + 1 < max_length:
            feed = torch.stack((new_tokens, torch.tensor(forced)), dim=1)
            two = model(feed, cache=cache, use_cache=True).logits.float()
            logits, ahead = two[:, 0], {"tokens": feed[:, 1], "logits": two[:, 1]}
        else:
            logits = model(new_tokens[:, None], cache=cache, use_cache=True).logits[:, -1].float()
    return [(seq[n_prompt:].tolist(), float(s)) for seq, s in zip(sequences, beam_scores)]
