"""How a critic reads text: the state and candidate split, and packed sequences with their attention mask.

A row's text is rendered by `pipeline.text.render_critic_input` and split into state and candidate action;
each `name(123)` is fed as `name 123` and underscores as spaces (fewer WordPieces), and the state's parts are
reordered so that the history comes before the long list of seen objects and the list of rooms last, so
truncation cuts those first (`_critic_order`).

Packed encoding (`encode`): one sequence holds a state and the candidates that share it,
[CLS] state [SEP] cand1 [SEP] cand2 [SEP] ...; a 4-D attention mask (`packed_attention_mask`) lets each
candidate see the state and itself only (the state sees no candidate), and position ids restart after the
state for each candidate, so a candidate's score does not depend on which candidates share its pack. The
state is encoded once per pack instead of once per candidate. The encoding's version (`INPUT_FORMAT`) is
stored with the checkpoint beside the rendering's.
"""

from __future__ import annotations

import os
import re

from pipeline.text import ACTION_SEP

# before torch loads, for callers that skip pipeline.orchestration (which sets it too, and says why)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402  (after OMP_WAIT_POLICY)

INPUT_FORMAT = "packed-state-candidates-v1"  # how `encode` turns texts into tokens; stored with checkpoints
# before: "state-action-pair/compact-ids-v2", one (state, candidate) BERT pair per text
CANDIDATE_TOKENS = 32  # a candidate's tokens at most, its [SEP] included (synthesized ones: median 16, max 32)
STATE_RESERVE = 16  # the state keeps max_length - 2 - this tokens, as a pair with a typical candidate did
MAX_PACK_CANDIDATES = 16  # candidates per pack; more rows of one state go to further packs
PACK_KEYS = ("input_ids", "token_type_ids", "position_ids", "segment_ids", "candidate_ids")
# padding of each pack key: segment -1 attends to padding only, candidate 0 is pooled nowhere
_PAD_VALUES = {"token_type_ids": 0, "position_ids": 0, "segment_ids": -1, "candidate_ids": 0}
_ID_RE = re.compile(r"\((\d+)\)")  # "cup(1002)" -> "cup 1002": "(", ")" are a WordPiece token each


def split_state_action(text: str) -> tuple[str, str]:
    """(state, "action: ...") of a render_critic_input text, compacted; a text without the separator is all state."""
    state, sep, action = text.partition(ACTION_SEP)
    state, action = (_critic_order(state), "action: " + action) if sep else (text, "")
    return _compact(state), _compact(action)


def _compact(text: str) -> str:
    return _ID_RE.sub(r" \1", text).replace("_", " ")


_STATE_ORDER = ("goal", "room", "holding", "history", "see", "rooms")  # what truncation may cut comes last


def _critic_order(state: str) -> str:
    """render_state's parts in `_STATE_ORDER`; a state with other parts (or a " | " in its goal) is kept as is."""
    parts = state.split(" | ")
    by_label = {p.partition(":")[0]: p for p in parts}
    if len(parts) != len(_STATE_ORDER) or set(by_label) != set(_STATE_ORDER):
        return state
    return " | ".join(by_label[k] for k in _STATE_ORDER)


def state_tokens(max_length: int) -> int:
    """How many state tokens a pack keeps (besides [CLS] and [SEP])."""
    return max(max_length // 2, max_length - 2 - STATE_RESERVE)


def max_positions(max_length: int) -> int:
    """One more than the largest position id `encode` gives at this max_length."""
    return max(max_length, state_tokens(max_length) + 2 + CANDIDATE_TOKENS)


def check_positions(config, max_length: int, where: str) -> None:
    limit = getattr(config, "max_position_embeddings", None)
    if limit is not None and max_positions(max_length) + position_offset(config) > int(limit):
        raise ValueError(
            f"{where}: max_length {max_length} needs {max_positions(max_length)} positions, the encoder has {limit}"
        )


def encode(tokenizer, texts: list[str], max_length: int, max_candidates: int = MAX_PACK_CANDIDATES) -> list[dict]:
    """Critic inputs as packed sequences, one state and up to `max_candidates` of its candidates each.

    Texts with the same state (everything before `ACTION_SEP`) share a pack, in first-seen order; a pack is
    also closed before it would pass `2 * max_length` tokens. Layout: [CLS] state [SEP] cand1 [SEP] cand2 [SEP]
    ..., each candidate at the positions it would have right after the state alone, token type 0 for the
    state and 1 for candidates. The state keeps its first `state_tokens(max_length)` tokens and a candidate
    its first `CANDIDATE_TOKENS - 1`, whatever its pack, so positions stay below `max_positions(max_length)`.
    A text without the separator is a pack alone whose state tokens (up to max_length - 2) are pooled. Each
    pack is a dict of lists (`PACK_KEYS`) plus `rows`: the indices in `texts` of its candidates, in order."""
    budget, state_budget = CANDIDATE_TOKENS, state_tokens(max_length)
    parts = [split_state_action(t) for t in texts]
    states = list(dict.fromkeys(s for s, _ in parts))
    state_ids = dict(zip(states, _token_ids(tokenizer, states))) if states else {}
    actions = [a for _, a in parts]
    action_ids = _token_ids(tokenizer, actions) if texts else []
    cls, sep = tokenizer.cls_token_id, tokenizer.sep_token_id
    packs: list[dict] = []
    open_pack: dict[str, dict] = {}
    for i, (state, action) in enumerate(parts):
        if not action:  # all state: pooled over the state's tokens
            ids = state_ids[state][: max_length - 2]
            n = len(ids) + 2
            packs.append(
                {
                    "input_ids": [cls, *ids, sep],
                    "token_type_ids": [0] * n,
                    "position_ids": list(range(n)),
                    "segment_ids": [0] * n,
                    "candidate_ids": [0, *([1] * len(ids)), 0],
                    "rows": [i],
                }
            )
            continue
        cand = [*action_ids[i][: budget - 1], sep]
        pack = open_pack.get(state)
        if pack is None or len(pack["rows"]) >= max_candidates or len(pack["input_ids"]) + len(cand) > 2 * max_length:
            ids = state_ids[state][:state_budget]
            n = len(ids) + 2
            pack = {
                "input_ids": [cls, *ids, sep],
                "token_type_ids": [0] * n,
                "position_ids": list(range(n)),
                "segment_ids": [0] * n,
                "candidate_ids": [0] * n,
                "rows": [],
                "state_len": n,
            }
            open_pack[state] = pack
            packs.append(pack)
        k, start = len(pack["rows"]) + 1, pack["state_len"]
        pack["input_ids"] += cand
        pack["token_type_ids"] += [1] * len(cand)
        pack["position_ids"] += range(start, start + len(cand))
        pack["segment_ids"] += [k] * len(cand)
        pack["candidate_ids"] += [k] * (len(cand) - 1) + [0]
        pack["rows"].append(i)
    for pack in packs:
        pack.pop("state_len", None)
    return packs


def _token_ids(tokenizer, texts: list[str]) -> list[list[int]]:
    return tokenizer(list(texts), add_special_tokens=False)["input_ids"]


def collate_packs(packs: list[dict], pad_token_id: int) -> dict:
    """Right-pads packs (dicts with `PACK_KEYS`) into tensors; `labels` and `weights` (one list per pack, if
    present) are concatenated in the order of the candidates, which is the order of the model's logits."""
    width = max(len(p["input_ids"]) for p in packs)
    batch = {}
    for key in PACK_KEYS:
        pad = pad_token_id if key == "input_ids" else _PAD_VALUES[key]
        batch[key] = torch.tensor([list(p[key]) + [pad] * (width - len(p[key])) for p in packs], dtype=torch.long)
    for key in ("labels", "weights"):
        if packs and key in packs[0]:
            batch[key] = torch.tensor([v for p in packs for v in p[key]], dtype=torch.float32)
    if packs and "lower_states" in packs[0]:  # frozen layers' outputs (`layer_cache`), zero-padded
        batch["lower_states"] = torch.stack(
            [torch.nn.functional.pad(p["lower_states"], (0, 0, 0, width - len(p["lower_states"]))) for p in packs]
        )
    return batch


def packed_attention_mask(segment_ids, dtype) -> "torch.Tensor":
    """[batch, 1, L, L] additive mask from segment ids (0 state, k candidate k, -1 padding): 0.0 where token i
    may attend to token j, the dtype's minimum elsewhere. State tokens see the state, a candidate sees the
    state and itself, padding sees padding (no empty rows, so no NaN)."""
    q, k = segment_ids.unsqueeze(2), segment_ids.unsqueeze(1)
    allowed = (q == k) | ((k == 0) & (q > 0))
    zero = torch.zeros((), dtype=dtype, device=segment_ids.device)
    return torch.where(allowed, zero, torch.finfo(dtype).min).unsqueeze(1)


_ABSOLUTE_FROM_PADDING = ("roberta", "xlm-roberta", "camembert")  # positions start at pad_token_id + 1


def position_offset(config) -> int:
    """What the encoder adds to `encode`'s position ids: RoBERTa-like models count from pad_token_id + 1."""
    return int(config.pad_token_id) + 1 if getattr(config, "model_type", "") in _ABSOLUTE_FROM_PADDING else 0
