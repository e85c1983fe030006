"""Packed encoding with a real encoder: a candidate's score and loss do not depend on its pack."""

import numpy as np
import pytest
import torch

from pipeline.critics.encoding import collate_packs, encode
from pipeline.critics.network import load_backbone
from tests.critics.critic_fakes import synthetic_frame, tiny_params

MAX_LENGTH = 128


@pytest.fixture(scope="module")
def minilm():
    """all-MiniLM-L6-v2 cut to 2 layers, eval mode, an untrained (seeded) head."""
    torch.manual_seed(0)
    params = tiny_params("minilm").model_copy(update={"num_layers": 2, "max_length": MAX_LENGTH})
    tok, model = load_backbone(params, "feasibility")
    return tok, model.eval()


@pytest.fixture(scope="module")
def texts():
    df = synthetic_frame(6, seed=3)
    return df["text"].tolist()  # 6 states, 6-7 candidates each


def _scores(tok, model, texts, **kw):
    packs = encode(tok, texts, MAX_LENGTH, **kw)
    with torch.inference_mode():
        logits = model(**collate_packs(packs, tok.pad_token_id))["logits"].double().numpy()
    out = np.full(len(texts), np.nan)
    out[[i for p in packs for i in p["rows"]]] = logits
    return out, packs


@pytest.mark.parametrize("attn", ["sdpa", "eager"])
def test_score_does_not_depend_on_the_pack(minilm, texts, attn):
    tok, model = minilm
    model.encoder.config._attn_implementation = attn
    try:
        packed, packs = _scores(tok, model, texts)
        assert len(packs) == 6 and all(len(p["rows"]) > 1 for p in packs)
        alone = np.array([_scores(tok, model, [t])[0][0] for t in texts])
        np.testing.assert_allclose(packed, alone, atol=1e-4)
        order = np.random.default_rng(0).permutation(len(texts))
        shuffled, _ = _scores(tok, model, [texts[i] for i in order])
        np.testing.assert_allclose(shuffled, packed[order], atol=1e-4)
        pairs, packs = _scores(tok, model, texts, max_candidates=2)
        assert max(len(p["rows"]) for p in packs) == 2
        np.testing.assert_allclose(pairs, packed, atol=1e-4)
        assert np.ptp(packed) > 1e-3  # the candidates do score differently
    finally:
        model.encoder.config._attn_implementation = "sdpa"


def test_the_state_in_a_pack_is_the_state_encoded_alone(minilm, texts):
    """State tokens see the state only: their states equal a plain (2-D mask) run on [CLS] state [SEP]."""
    from pipeline.critics.encoding import packed_attention_mask, split_state_action

    tok, model = minilm
    state, _ = split_state_action(texts[0])
    plain = tok([state], return_tensors="pt")
    batch = collate_packs(encode(tok, texts[:5], MAX_LENGTH), tok.pad_token_id)
    n = plain["input_ids"].shape[1]
    assert batch["input_ids"][0, :n].tolist() == plain["input_ids"][0].tolist()
    with torch.inference_mode():
        want = model.encoder(**plain).last_hidden_state[0]
        got = model.encoder(
            input_ids=batch["input_ids"],
            token_type_ids=batch["token_type_ids"],
            position_ids=batch["position_ids"],
            attention_mask=packed_attention_mask(batch["segment_ids"], torch.float32),
        ).last_hidden_state[0, :n]
    torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("kind", ["feasibility", "quality"])
def test_packed_batch_loss_is_the_per_row_loss(minilm, texts, kind):
    from pipeline.critics.training import labels_for

    tok, model = minilm
    model.kind = kind
    try:
        df = synthetic_frame(6, seed=3)
        labels = labels_for(df, kind)
        weights = np.random.default_rng(1).uniform(0.5, 3.0, len(df)).astype(np.float32)

        def batch(rows):
            packs = encode(tok, [texts[i] for i in rows], MAX_LENGTH)
            for p in packs:
                p["labels"] = [float(labels[rows[i]]) for i in p["rows"]]
                p["weights"] = [float(weights[rows[i]]) for i in p["rows"]]
            return collate_packs(packs, tok.pad_token_id), len(packs)

        rows = list(range(len(df)))
        packed, n_packs = batch(rows)
        assert n_packs == 6
        with torch.no_grad():
            loss = model(**packed)["loss"].item()
            each = [model(**batch([i])[0])["loss"].item() for i in rows]
            unweighted = model(**{k: v for k, v in packed.items() if k != "weights"})["loss"].item()
        assert loss == pytest.approx(float(np.dot(each, weights) / weights.sum()), abs=1e-5)
        assert unweighted == pytest.approx(float(np.mean(each)), abs=1e-5)
        model.rows_per_pack = 2.5  # training's normalisation: the same sum, over a constant per pack
        with torch.no_grad():
            fixed = model(**packed)["loss"].item()
        assert fixed == pytest.approx(float(np.dot(each, weights)) / (2.5 * n_packs), abs=1e-5)
    finally:
        model.kind = "feasibility"
        model.rows_per_pack = None


def test_packed_backward_reaches_every_candidate(minilm, texts):
    tok, model = minilm
    packs = encode(tok, texts[:7], MAX_LENGTH)
    for p in packs:
        p["labels"] = [1.0] * len(p["rows"])
    model.train()
    try:
        out = model(**collate_packs(packs, tok.pad_token_id))
        out["loss"].backward()
        assert out["logits"].shape == (7,) and model.head.weight.grad is not None
        assert torch.isfinite(model.encoder.embeddings.word_embeddings.weight.grad).all()
    finally:
        model.zero_grad(set_to_none=True)
        model.eval()


def test_int8_scores_do_not_depend_on_the_batch(minilm, texts):
    from pipeline.critics.quantization import quantize_int8

    tok, model = minilm
    q = quantize_int8(model)
    fp, _ = _scores(tok, model, texts)
    packed, _ = _scores(tok, q, texts)
    alone = np.array([_scores(tok, q, [t])[0][0] for t in texts])
    assert np.isfinite(packed).all()
    # per-token scales: only fp32 attention sums differ with the batch, now and then flipping one rounding
    # (one scale per batch moved every score, by up to ~0.1)
    assert np.mean(packed == alone) >= 0.5 and np.abs(packed - alone).max() < 0.01
    assert np.abs(packed - fp).max() < 0.1


def test_dataset_packs_the_rows_of_a_state(minilm):
    from pipeline.critics.training import _dataset, row_weights

    tok, _ = minilm
    df = synthetic_frame(5, seed=4)
    w = row_weights(df, "feasibility", "verb")
    ds = _dataset(df, "feasibility", tok, MAX_LENGTH, w)
    states = df["text"].str.partition(" || action: ")[0]
    assert len(ds) == states.nunique() == 5
    assert sum(len(x) for x in ds["labels"]) == len(df)
    np.testing.assert_allclose(np.concatenate(ds["weights"]), w, rtol=1e-6)  # rows stay in order within a state
    np.testing.assert_array_equal(np.concatenate(ds["labels"]), df["feasible"].to_numpy(np.float32))
