"""A tiny end-to-end training of C_F, C_Q and DGAP whose held-out metrics beat trivial baselines."""

import json

import numpy as np
import pandas as pd
import pytest


from pipeline.critics.evaluation import evaluate_critics
from pipeline.critics.encoding import encode, split_state_action
from pipeline.critics.network import META_FILE
from pipeline.critics.training import (
    CriticDataError,
    critic_rows,
    load_critic_data,
    sample_rows,
    train_critic,
)
from pipeline.text import ACTION_SEP, CRITIC_RENDERING_VERSION
from tests.critics.critic_fakes import synthetic_frame, trained_critics
from tests.params_helpers import default_params


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return trained_critics(tmp_path_factory)


@pytest.fixture(scope="module")
def report(trained):
    return evaluate_critics(
        {"feasibility": trained["cf"], "quality": trained["cq"], "dgap": trained["dgap"]},
        {"validation": trained["val"], "novel_scenes": trained["test"]},
    )


def test_meta_records_rendering_and_training(trained):
    for kind, d in (("feasibility", trained["cf"]), ("quality", trained["cq"]), ("dgap", trained["dgap"])):
        meta = json.loads((d / META_FILE).read_text())
        assert meta["kind"] == kind and meta["rendering_version"] == CRITIC_RENDERING_VERSION
        assert meta["max_length"] == 96 and meta["backbone"] == str(trained["backbone"])
        assert meta["val_metrics"] and "train_seconds" not in meta  # a run fact: in the stage's report, not the model
        assert trained["metas"][kind]["train_seconds"] > 0
        assert (d / "config.json").is_file() and (d / "tokenizer.json").is_file()
    train = trained["train"]
    assert trained["metas"]["feasibility"]["train_rows"] == len(train)
    assert trained["metas"]["dgap"]["train_rows"] == len(train)
    assert trained["metas"]["quality"]["train_rows"] == int((train.feasible == 1).sum())  # C_Q: feasible rows only
    assert trained["metas"]["feasibility"]["loss"] == "bce" and trained["metas"]["quality"]["loss"] == "mse"


def test_feasibility_beats_majority(report, trained):
    test = trained["test"]
    majority = max(test.feasible.mean(), 1 - test.feasible.mean())
    cf = report["splits"]["novel_scenes"]["cf"]
    assert cf["accuracy"] > majority + 0.05
    assert cf["roc_auc"] > 0.8 and 0 < cf["f1"] <= 1
    assert set(cf["accuracy_by_perturbation"]) >= {"expert", "malformed", "unknown_id"}
    assert sum(v["n"] for v in cf["accuracy_by_perturbation"].values()) == len(test)


def test_regressors_beat_constant_mean(report, trained):
    test = trained["test"]
    feasible = test[test.feasible == 1]
    cq = report["splits"]["novel_scenes"]["cq"]
    assert cq["n"] == len(feasible)
    assert cq["mse"] < 0.7 * feasible.score.var(ddof=0) and cq["spearman"] > 0.5
    dgap = report["splits"]["novel_scenes"]["dgap"]
    assert dgap["n"] == len(test) and dgap["mse"] < 0.7 * test.score.var(ddof=0)


def test_report_is_json(report):
    json.loads(json.dumps(report, allow_nan=False))
    assert set(report["splits"]) == {"validation", "novel_scenes"}
    assert "cf_accuracy_novel_scenes" in report["targets"]


def test_packed_encoding_keeps_the_action(trained):
    from transformers import AutoTokenizer

    from pipeline.critics.encoding import CANDIDATE_TOKENS, state_tokens

    tok = AutoTokenizer.from_pretrained(str(trained["backbone"]))
    text = "goal: x | see: " + " ".join(f"cup({i})" for i in range(200)) + " || action: grab plate(7)"
    state, action = split_state_action(text)
    assert action == "action: grab plate 7" and state.startswith("goal: x | see: cup 0 cup 1 ")
    (pack,) = encode(tok, [text], 48)
    ids, pooled = pack["input_ids"], pack["candidate_ids"]
    n_state = state_tokens(48) + 2
    assert len(ids) == n_state + len(tok.tokenize("action: grab plate 7")) + 1 and pack["rows"] == [0]
    assert tok.decode(ids).endswith("[SEP] action : grab plate 7 [SEP]")  # the state was cut, not the action
    assert tok.decode([t for t, m in zip(ids, pooled) if m]) == "action : grab plate 7"  # the pooled tokens
    assert pack["token_type_ids"] == [0] * n_state + [1] * (len(ids) - n_state)
    assert pack["position_ids"] == list(range(len(ids)))
    long = "s || action: " + " ".join(["walk"] * 100)
    assert len(encode(tok, [long], 48)[0]["input_ids"]) == 3 + CANDIDATE_TOKENS  # [CLS] s [SEP] + candidate
    (alone,) = encode(tok, ["no separator here"], 48)  # all state: its text tokens are pooled
    assert sum(alone["candidate_ids"]) == len(tok.tokenize("no separator here")) and set(alone["segment_ids"]) == {0}
    # raw planner text that is not an action keeps its parentheses
    assert split_state_action("s || action: grab ((cup")[1] == "action: grab ((cup"


def test_rows_of_one_state_share_a_pack(trained):
    from transformers import AutoTokenizer

    from pipeline.critics.encoding import collate_packs

    tok = AutoTokenizer.from_pretrained(str(trained["backbone"]))
    texts = ["goal: a || action: walk cup(1)", "goal: b || action: grab x(2)", "goal: a || action: open box(3)"]
    packs = encode(tok, texts, 64)
    assert [p["rows"] for p in packs] == [[0, 2], [1]]
    p = packs[0]
    n_state = len(tok.tokenize("goal: a")) + 2
    c1, c2 = len(tok.tokenize("action: walk cup 1")) + 1, len(tok.tokenize("action: open box 3")) + 1
    assert tok.decode(p["input_ids"]) == "[CLS] goal : a [SEP] action : walk cup 1 [SEP] action : open box 3 [SEP]"
    assert p["segment_ids"] == [0] * n_state + [1] * c1 + [2] * c2
    assert p["candidate_ids"] == [0] * n_state + [1] * (c1 - 1) + [0] + [2] * (c2 - 1) + [0]
    # each candidate at the positions it has right after the state alone
    assert p["position_ids"] == list(range(n_state + c1)) + list(range(n_state, n_state + c2))
    assert p["token_type_ids"] == [0] * n_state + [1] * (c1 + c2)
    assert [q["rows"] for q in encode(tok, texts, 64, max_candidates=1)] == [[0], [1], [2]]
    batch = collate_packs([{**q, "labels": [1.0] * len(q["rows"])} for q in packs], tok.pad_token_id)
    assert batch["input_ids"].shape == batch["segment_ids"].shape == (2, len(p["input_ids"]))
    assert (batch["segment_ids"][1, -3:] == -1).all() and (batch["candidate_ids"][1, -3:] == 0).all()
    assert batch["labels"].shape == (3,)


def test_packed_attention_mask():
    import torch

    from pipeline.critics.encoding import packed_attention_mask

    seg = torch.tensor([[0, 0, 1, 1, 2, -1]])
    m = packed_attention_mask(seg, torch.float32)
    assert m.shape == (1, 1, 6, 6) and m.dtype == torch.float32
    allowed = (m[0, 0] == 0).int().tolist()
    assert allowed == [
        [1, 1, 0, 0, 0, 0],  # state: the state
        [1, 1, 0, 0, 0, 0],
        [1, 1, 1, 1, 0, 0],  # candidate 1: the state and itself
        [1, 1, 1, 1, 0, 0],
        [1, 1, 0, 0, 1, 0],  # candidate 2
        [0, 0, 0, 0, 0, 1],  # padding: padding only, never an empty row
    ]
    assert m.min().item() == torch.finfo(torch.float32).min


def test_history_comes_before_the_seen_objects_so_truncation_cuts_those(trained):
    from transformers import AutoTokenizer

    tok = AutoTokenizer.from_pretrained(str(trained["backbone"]))
    seen = " ".join(f"kitchen_counter({i})[closed]" for i in range(100))
    text = (
        f"goal: put cup(5) on table(9) | rooms: kitchen(1) bath_room(2) | room: kitchen(1) | holding: cup(5) | "
        f"see: {seen} | history: walk cup(5) ; grab cup(5) || action: putback cup(5) table(9)"
    )
    state, action = split_state_action(text)
    assert state.startswith(
        "goal: put cup 5 on table 9 | room: kitchen 1 | holding: cup 5 | history: walk cup 5 ; grab cup 5"
        " | see: kitchen counter 0[closed] "
    )
    assert state.endswith(" | rooms: kitchen 1 bath room 2") and action == "action: putback cup 5 table 9"
    decoded = tok.decode(encode(tok, [text], 64)[0]["input_ids"])
    assert "history : walk cup 5 ; grab cup 5" in decoded and "rooms" not in decoded
    # a goal with " | " in it (or any other set of parts) is left in its order, only compacted
    odd = "goal: a | b | see: x(1) | history: none || action: walk x(1)"
    assert split_state_action(odd)[0] == "goal: a | b | see: x 1 | history: none"


def test_sample_takes_whole_states():
    df = synthetic_frame(60, 3)
    s = sample_rows(df, 100, seed=1)
    assert 90 <= len(s) <= 100
    state = lambda d: d["text"].str.partition(ACTION_SEP)[0]  # noqa: E731
    full = state(df).value_counts()
    kept = state(s).value_counts()
    assert (kept == full[kept.index]).all()  # every kept state with all its rows, so they share a pack
    share = df.kind.value_counts(normalize=True)
    assert (s.kind.value_counts(normalize=True) - share).abs().max() < 0.1
    assert sample_rows(df, 100, seed=1).equals(s)
    assert len(sample_rows(df, None, 0)) == len(df)
    assert (critic_rows(df, "quality").feasible == 1).all()


def test_verb_balance_weights_only_outnumbered_feasible_rows_up():
    from pipeline.critics.training import row_weights

    rows = [("open box(1)", 1)] * 2 + [("open box(1)", 0)] * 6 + [("walk box(1)", 1)] * 8 + [("walk box(9)", 0)] * 2
    df = pd.DataFrame({"text": [f"s || action: {a}" for a, _ in rows], "feasible": [f for _, f in rows]})
    w = row_weights(df, "feasibility", "verb")
    assert w.mean() == pytest.approx(1.0)
    openers, walks = df.text.str.contains("open"), df.text.str.contains("walk")
    assert w[openers & (df.feasible == 1)].sum() == pytest.approx(w[openers & (df.feasible == 0)].sum())
    assert len(set(np.round(w[walks], 6))) == 1  # feasible walks already outnumber infeasible ones: untouched
    assert row_weights(df, "quality", "verb") is None and row_weights(df, "feasibility", "none") is None


def test_weighted_loss_is_the_weighted_mean():
    import torch

    from pipeline.critics.network import CandidatePooledCritic

    class Encoder(torch.nn.Module):
        config = type("C", (), {"hidden_size": 2, "hidden_dropout_prob": 0.0, "pad_token_id": 0})()

        def forward(self, input_ids, attention_mask, position_ids, **kw):
            return type("O", (), {"last_hidden_state": input_ids.unsqueeze(-1).float().repeat(1, 1, 2)})()

    model = CandidatePooledCritic(Encoder(), "feasibility").eval()
    batch = dict(  # one pack: candidates 1 and 2 of one state
        input_ids=torch.tensor([[5, 1, 2, 3, 4]]),
        segment_ids=torch.tensor([[0, 1, 1, 2, 2]]),
        candidate_ids=torch.tensor([[0, 1, 1, 2, 2]]),
        position_ids=torch.tensor([[0, 1, 2, 1, 2]]),
        labels=torch.tensor([1.0, 0.0]),
    )
    out = model(**batch, weights=torch.tensor([3.0, 1.0]))
    assert out["logits"].shape == (2,)
    each = torch.nn.functional.binary_cross_entropy_with_logits(out["logits"], batch["labels"], reduction="none")
    assert out["loss"].item() == pytest.approx(((3 * each[0] + each[1]) / 4).item())
    assert model(**batch)["loss"].item() == pytest.approx(each.mean().item())


def test_bad_training_data(tmp_path, trained):
    params = trained["params"]
    good = trained["val"]
    with pytest.raises(CriticDataError, match="missing column"):
        train_critic("feasibility", good.drop(columns=["score"]), good, params, tmp_path / "x")
    with pytest.raises(CriticDataError, match="'feasible' must be 0/1"):
        train_critic("feasibility", good.assign(feasible=2), good, params, tmp_path / "x")
    with pytest.raises(CriticDataError, match="only one class"):
        train_critic("feasibility", good[good.feasible == 1], good, params, tmp_path / "x")
    with pytest.raises(FileNotFoundError, match="cannot be loaded offline"):
        train_critic(
            "feasibility", good, good, params.model_copy(update={"backbone": str(tmp_path / "nope")}), tmp_path / "x"
        )
    with pytest.raises(ValueError, match="num_layers=5 exceeds"):
        train_critic("feasibility", good, good, params.model_copy(update={"num_layers": 5}), tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_missing_or_corrupt_dataset(tmp_path):
    with pytest.raises(FileNotFoundError, match="train.parquet"):
        load_critic_data(tmp_path / "train.parquet")
    (tmp_path / "bad.parquet").write_bytes(b"not parquet")
    with pytest.raises(ValueError, match="bad.parquet"):
        load_critic_data(tmp_path / "bad.parquet")
    pd.DataFrame({"text": ["a"]}).to_parquet(tmp_path / "cols.parquet")
    with pytest.raises(CriticDataError, match="cols.parquet.*missing column"):
        load_critic_data(tmp_path / "cols.parquet")


def test_table1_preset():
    p = default_params(critics={"preset": "table1", "table1_backbone": "/models/roberta-base"}).critics
    for kind in ("feasibility", "quality", "dgap"):
        t = p.train_params(kind)
        assert (
            t.backbone,
            t.max_length,
            t.learning_rate,
            t.batch_size,
            t.epochs,
            t.seed,
            t.weight_decay,
            t.warmup_ratio,
        ) == ("/models/roberta-base", 256, 1e-5, 32, 5.0, 42, 0.01, 0.1)
        assert t.num_layers is None and t.max_train_rows is None
    cpu = default_params(critics={"preset": "cpu"}).critics
    assert cpu.train_params("quality") == cpu.quality  # no preset: params.yaml's own section


def test_a_critic_directory_of_another_kind_is_refused(trained):
    with pytest.raises(ValueError, match="expected a quality critic, found kind 'feasibility'"):
        evaluate_critics({"quality": trained["cf"]}, {"novel_scenes": trained["test"]})
