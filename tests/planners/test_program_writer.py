"""The program writer: the expert's program by class as its target, a trained writer's programs parse and run,
and its checkpoint is checked before use."""

import json

import pytest
from transformers import PreTrainedTokenizerFast

from pipeline.agents.program_executor import executable_lines
from pipeline.planners.local import CheckpointError, build_tokenizer
from pipeline.planners.program_writer import (
    ProgramWriter,
    apartment_objects,
    parse_line,
    program_example,
    split_program,
    train_program_writer,
)
from tests.fixtures import kitchen_episode
from tests.params_helpers import section
from tests.training_helpers import one_training_thread

TINY = dict(n_layer=2, n_head=2, n_embd=64, epochs=80, batch_size=4, learning_rate=3e-3, max_length=384)


@pytest.fixture(scope="module")
def episodes():
    return [kitchen_episode(1, "a"), kitchen_episode(1, "b", into="table")]


@pytest.fixture(scope="module")
def trained(tmp_path_factory, episodes):
    out = tmp_path_factory.mktemp("writer")
    examples = [program_example(ep) for ep in episodes]
    with one_training_thread():
        meta = train_program_writer(examples, examples[:1], section("planner.program_writer", **TINY), out)
    return out, meta


def test_the_target_is_the_expert_plan_by_class_without_its_walks_into_rooms():
    episode = kitchen_episode(2)
    ex = program_example(episode)
    assert split_program(ex.target) == [
        "walk microwave",
        "open microwave",
        *["walk plate", "grab plate", "walk microwave", "putin plate microwave"] * 2,
    ]
    assert " | objects: " in ex.prompt and ex.prompt.endswith(" => ")
    env, _ = episode.make_env()
    objects = apartment_objects(env.state)
    assert objects == sorted(set(objects)) and {"plate", "microwave", "dining_room"} <= set(objects)
    assert all(f" {c} " in ex.prompt + " " for c in objects)


def test_a_program_written_for_a_training_episode_parses_and_runs(trained, episodes):
    out, meta = trained
    writer = ProgramWriter(out)
    for ep in episodes:
        env, obs = ep.make_env()
        (program,) = writer.write(ep.goal_text, obs, ep.goal_classes(), apartment_objects(env.state))
        assert program == split_program(program_example(ep).target)
        assert all(parse_line(line) for line in program)
        executed, lines, solved = executable_lines(ep, program)
        assert executed == lines and solved


def test_sampled_programs_are_seeded(trained, episodes):
    writer = ProgramWriter(trained[0])
    ep = episodes[0]
    env, obs = ep.make_env()
    args = (ep.goal_text, obs, ep.goal_classes(), apartment_objects(env.state))
    hot = dict(n=6, temperature=3.0, top_p=1.0)
    assert writer.write(*args, **hot, seed=1) == writer.write(*args, **hot, seed=1)
    assert writer.write(*args, **hot, seed=1) != writer.write(*args, **hot, seed=2)
    with pytest.raises(ValueError, match="greedy"):
        writer.write(*args, n=2)


def test_a_warm_start_grows_the_vocabulary_by_the_words_it_lacks(trained, tmp_path):
    out, _ = trained
    base = PreTrainedTokenizerFast.from_pretrained(out)
    grown = build_tokenizer(["walk unicorn_lamp ; grab plate"], base=base)
    assert len(grown) == len(base) + 1 and all(grown.get_vocab()[w] == i for w, i in base.get_vocab().items())
    assert "[UNK]" not in grown.convert_ids_to_tokens(grown("walk unicorn_lamp")["input_ids"])
    example = program_example(kitchen_episode(1, "d"))
    example.target += " ; switchon unicorn_lamp"
    with one_training_thread():
        train_program_writer(
            [example], [example], section("planner.program_writer", **{**TINY, "epochs": 1}), tmp_path, out
        )
    vocab = PreTrainedTokenizerFast.from_pretrained(tmp_path).get_vocab()
    assert {"unicorn_lamp", "switchon"} <= set(vocab) and all(vocab[w] == i for w, i in base.get_vocab().items())
    ProgramWriter(tmp_path)


def test_checkpoint_errors(trained, tmp_path):
    out, _ = trained
    with pytest.raises(CheckpointError, match="train_program_writer"):
        ProgramWriter(tmp_path)
    meta = json.loads((out / "planner_meta.json").read_text())
    for name, broken in {"kind": {**meta, "kind": None}, "corrupt": None}.items():
        d = tmp_path / name
        d.mkdir()
        (d / "planner_meta.json").write_text("{not json" if broken is None else json.dumps(broken))
        with pytest.raises(CheckpointError, match="not a program writer" if name == "kind" else "corrupt"):
            ProgramWriter(d)
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "planner_meta.json").write_text(json.dumps(meta))
    (garbage / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot load"):
        ProgramWriter(garbage)


def test_the_grammar_allows_a_verb_then_its_classes_then_a_line_end():
    import torch

    from pipeline.planners.program_writer import ProgramGrammar

    tok = build_tokenizer(["walk grab putin plate microwave cup ; fly"])
    v = tok.get_vocab()
    grammar = ProgramGrammar(tok, ["plate", "microwave", "unicorn"], n_prompt=0, frequency_penalty=0.5)

    def allowed(*words):
        return {w for w, i in v.items() if grammar.allowed([v[x] for x in words])[i]}

    assert allowed() == allowed("walk", "plate", ";") == {"walk", "grab", "putin"}
    assert allowed("walk") == allowed("putin", "plate") == {"plate", "microwave"}
    assert allowed("walk", "plate") == allowed("putin", "plate", "microwave") == {";", "[EOS]"}
    scores = grammar(
        torch.tensor([[v["walk"], v["plate"], v[";"], v["walk"], v["plate"], v[";"]]]), torch.zeros(1, len(tok))
    )
    assert scores[0, v["walk"]] == -1.0 and scores[0, v["grab"]] == 0.0 and scores[0, v["fly"]] == -float("inf")
