"""Frozen lower encoder layers, run once per pack before training (issue 32: cheaper rows).

Under the packed mask (`model.packed_attention_mask`) a state's tokens see only the state and a candidate's
tokens see only the state and themselves, so a frozen layer's output for a pack is fixed by its tokens: it
can be computed once, before the first epoch, and each training step runs only the layers that learn. With
`frozen_layers` of `num_layers` frozen, a step's forward and backward cover the upper layers only, and the
embeddings and frozen layers keep their pretrained weights (the optimizer never sees them). Dropout inside
the frozen layers is off (they run in eval mode once); the saved checkpoint is an ordinary encoder, so
scoring is unchanged.
"""

from __future__ import annotations

import torch


def encoder_layers(encoder) -> torch.nn.ModuleList:
    """The encoder's transformer blocks (BERT, RoBERTa and relatives keep them at `encoder.encoder.layer`)."""
    layers = getattr(getattr(encoder, "encoder", None), "layer", None)
    if not isinstance(layers, torch.nn.ModuleList) or not hasattr(encoder, "_create_attention_masks"):
        raise ValueError(
            f"frozen_layers needs a BERT-style encoder (embeddings, encoder.layer); {type(encoder).__name__} is not one"
        )
    return layers


def freeze_lower(encoder, frozen_layers: int) -> None:
    """The embeddings and the first `frozen_layers` blocks stop learning."""
    layers = encoder_layers(encoder)
    if not 0 < frozen_layers < len(layers):
        raise ValueError(f"frozen_layers={frozen_layers}: must be at least 1 and below the {len(layers)} layers kept")
    for module in (encoder.embeddings, *layers[:frozen_layers]):
        for p in module.parameters():
            p.requires_grad_(False)


def run_blocks(encoder, hidden: torch.Tensor, additive_mask: torch.Tensor, start: int, stop: int | None = None):
    """Blocks start..stop over `hidden`, with the mask prepared as the encoder's own forward prepares it."""
    mask, _ = encoder._create_attention_masks(
        attention_mask=additive_mask,
        encoder_attention_mask=None,
        embedding_output=hidden,
        encoder_hidden_states=None,
        cache=None,
        position_ids=None,
    )
    for block in encoder_layers(encoder)[start:stop]:
        hidden = block(hidden, mask)
    return hidden


def lower_states(model, batch: dict, frozen_layers: int) -> torch.Tensor:
    """[packs, width, hidden]: the output of the first `frozen_layers` blocks for a collated batch of packs."""
    from pipeline.critics.encoding import packed_attention_mask

    encoder = model.encoder
    extra = {"token_type_ids": batch["token_type_ids"]} if model.use_token_types else {}
    hidden = encoder.embeddings(
        input_ids=batch["input_ids"], position_ids=batch["position_ids"] + model.position_offset, **extra
    )
    mask = packed_attention_mask(batch["segment_ids"], hidden.dtype)
    return run_blocks(encoder, hidden, mask, 0, frozen_layers)


def with_lower_states(model, examples: list[dict], frozen_layers: int, pad_token_id: int, batch_packs: int = 16):
    """Each example (a pack: `PACK_KEYS`, labels, ...) gains `lower_states` [its length, hidden], computed in
    eval mode without gradients, packs of similar length together (less padding)."""
    from pipeline.critics.encoding import collate_packs

    was_training = model.training
    model.eval()
    order = sorted(range(len(examples)), key=lambda i: len(examples[i]["input_ids"]))
    out = [dict(ex) for ex in examples]
    with torch.no_grad():
        for start in range(0, len(order), batch_packs):
            idx = order[start : start + batch_packs]
            batch = collate_packs([examples[i] for i in idx], pad_token_id)
            states = lower_states(model, batch, frozen_layers)
            for row, i in enumerate(idx):
                out[i]["lower_states"] = states[row, : len(examples[i]["input_ids"])].clone()
    model.train(was_training)
    return out
