"""Frozen lower layers run once (pipeline.critics.layer_cache): the upper blocks over the cached outputs give
the full model's scores, and training leaves the frozen weights untouched."""

import numpy as np
import pytest
import torch

from pipeline.critics.layer_cache import freeze_lower, with_lower_states
from pipeline.critics.encoding import collate_packs, encode
from pipeline.critics.network import load_backbone
from tests.critics.critic_fakes import synthetic_frame, tiny_params

MAX_LENGTH = 128


@pytest.fixture(scope="module")
def minilm():
    torch.manual_seed(0)
    params = tiny_params("minilm").model_copy(update={"num_layers": 3, "max_length": MAX_LENGTH})
    tok, model = load_backbone(params, "quality")
    return tok, model.eval()


def _full_and_cached(tok, model, texts, frozen):
    packs = encode(tok, texts, MAX_LENGTH)
    cached = with_lower_states(model, packs, frozen, tok.pad_token_id)
    model.frozen_layers = frozen
    try:
        with torch.inference_mode():
            full = model(**collate_packs(packs, tok.pad_token_id))["logits"].double().numpy()
            upper = model(**collate_packs(cached, tok.pad_token_id))["logits"].double().numpy()
    finally:
        model.frozen_layers = 0
    return full, upper


@pytest.mark.parametrize("frozen", [1, 2])
def test_cached_lower_layers_give_the_full_models_scores_for_packs(minilm, frozen):
    tok, model = minilm
    texts = synthetic_frame(4, seed=5)["text"].tolist()  # 4 states of 6-7 candidates: packs of unequal width
    full, upper = _full_and_cached(tok, model, texts, frozen)
    assert len(full) == len(texts) and np.ptp(full) > 1e-3
    np.testing.assert_allclose(upper, full, atol=1e-4)


def test_cached_lower_layers_give_the_full_models_score_for_one_candidate(minilm):
    tok, model = minilm
    text = synthetic_frame(1, seed=6)["text"].tolist()[:1]
    full, upper = _full_and_cached(tok, model, text, 2)
    np.testing.assert_allclose(upper, full, atol=1e-4)


def test_the_cache_is_not_the_embeddings_alone(minilm):
    """A cache one block short (the wrong start) scores differently: the test above can fail."""
    tok, model = minilm
    texts = synthetic_frame(2, seed=5)["text"].tolist()
    packs = encode(tok, texts, MAX_LENGTH)
    cached = with_lower_states(model, packs, 1, tok.pad_token_id)
    model.frozen_layers = 2
    try:
        with torch.inference_mode():
            full = model(**collate_packs(packs, tok.pad_token_id))["logits"].numpy()
            wrong = model(**collate_packs(cached, tok.pad_token_id))["logits"].numpy()
    finally:
        model.frozen_layers = 0
    assert np.abs(full - wrong).max() > 1e-3


def test_freeze_lower_stops_the_embeddings_and_lower_blocks_only(minilm):
    _, model = minilm
    params = tiny_params("minilm").model_copy(update={"num_layers": 3})
    _, fresh = load_backbone(params, "quality")
    freeze_lower(fresh.encoder, 2)
    layers = fresh.encoder.encoder.layer
    assert not any(p.requires_grad for p in fresh.encoder.embeddings.parameters())
    assert not any(p.requires_grad for block in layers[:2] for p in block.parameters())
    assert all(p.requires_grad for p in layers[2].parameters()) and fresh.head.weight.requires_grad
    with pytest.raises(ValueError, match="frozen_layers=3"):
        freeze_lower(fresh.encoder, 3)
