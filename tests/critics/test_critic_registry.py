"""`pipeline.critics.base.CRITICS` is the one home of a critic's identity: dvc.yaml's foreach, the stages, the
model, the scorer, the evaluation and the agents read it, and a new critic is one entry there (plus the files in
NEW_CRITIC_FILES, at most 5)."""

import ast
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline import dvc_stages
from pipeline.agents.registry import METHODS, _critic
from pipeline.config import CriticsParams
from pipeline.critics import base
from pipeline.critics.base import CRITICS, CriticSpec, critic_dirs, kind_spec, kinds, reads
from tests.critics.critic_fakes import synthetic_frame
from tests.params_helpers import default_params

REPO = Path(__file__).resolve().parents[2]
STAGES = dvc_stages.load(REPO / "dvc.yaml")

# What adding a critic touches: its entry (base.py); its foreach entry and its model dir among the deps of the
# stages that load it (dvc.yaml); with a params section of its own, that section (params.yaml) and its
# CriticsParams field (config.py); with a new agent method that reads it, that method (agents/registry.py).
NEW_CRITIC_FILES = (
    "pipeline/critics/base.py",
    "dvc.yaml",
    "params.yaml",
    "pipeline/config.py",
    "pipeline/agents/registry.py",
)

# a regression critic of a kind of its own, trained with C_Q's params, read by no agent yet
DUMMY = CriticSpec(
    name="novelty",
    kind="novelty",
    short="cn",
    label_column="score",
    rows="all",
    loss="mse",
    output="score",
    scorer="QualityScorer",
    label_center=2.0,
    label_scale=4.0,
    params="quality",
    agents=(),
    tune=False,
    aliases=("c_n",),
)


def foreach_of_registry() -> dict:
    return {s.short: {"critic": s.name, "params": f"critics.{s.params}"} for s in CRITICS.values()}


def dvc_foreach() -> dict:
    return yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["train_critic"]["foreach"]


def _paths(entries) -> list[str]:
    return [e if isinstance(e, str) else next(iter(e)) for e in entries or []]


def test_each_kind_is_defined_by_the_entry_named_after_it():
    assert kinds() == ("feasibility", "quality", "dgap")
    for s in CRITICS.values():
        own = kind_spec(s.kind)
        assert own.name == own.kind == s.kind
        same = ("label_column", "rows", "loss", "output", "scorer", "label_center", "label_scale")
        assert {f: getattr(s, f) for f in same} == {f: getattr(own, f) for f in same}, s.name
    shorts = [s.short for s in CRITICS.values()]
    keys = [k for s in CRITICS.values() for k in (s.name, *s.aliases)]
    assert len(set(shorts)) == len(shorts) and len(set(keys)) == len(keys)
    with pytest.raises(ValueError, match="unknown critic kind 'novelty'"):
        kind_spec("novelty")


def test_the_identities_the_stages_and_reports_have_always_had():
    # dvc.lock's outs and the records' run keys (the critic_dirs of the tune and evaluate specs) depend on these
    assert (
        critic_dirs(tune=True)
        == critic_dirs()
        == {"feasibility": "models/cf", "quality": "models/cq", "dgap": "models/dgap"}
    )
    q = CRITICS["quality"]
    assert (q.kind, q.label_column, q.params, q.train_report) == (
        "quality",
        "score",
        "quality",
        "reports/critic_cq_train.json",
    )
    assert [CRITICS[n].label_center for n in ("feasibility", "quality", "dgap")] == [0.0, 6.5, 5.0]
    assert reads("ddcg") == ("feasibility", "quality") and reads("ddcg_oracle_cq") == ("feasibility",)
    assert reads("ddcg_oracle") == () and reads("dgap") == ("dgap",) and reads("ddcg_no_cf") == ("quality",)


def test_dvc_yamls_training_stages_are_the_registrys():
    assert list(dvc_foreach().items()) == list(foreach_of_registry().items())
    trains = [n for n in STAGES if n.startswith("train_critic")]
    assert trains == [s.stage for s in CRITICS.values()]
    for s in CRITICS.values():
        st = STAGES[s.stage]
        assert st["cmd"] == f"python stages/train_critic.py {s.name}"
        assert st["params"][0] == f"critics.{s.params}"
        assert _paths(st["outs"]) == [s.model_dir]
        assert _paths(st["metrics"]) == [s.train_report, f"{s.curves_dir}/metrics.json"]
        assert _paths(st["plots"]) == [f"{s.curves_dir}/plots/metrics"]
        assert s.params in CriticsParams.model_fields
    # the old stage names are gone from the DAG
    assert not {"train_cf", "train_cq", "train_dgap"} & set(STAGES)


def test_the_stages_that_load_critics_depend_on_their_directories():
    def critic_deps(stage):
        return {d for d in _paths(STAGES[stage]["deps"]) if d in {s.model_dir for s in CRITICS.values()}}

    assert critic_deps("tune") == set(critic_dirs(tune=True).values())
    assert critic_deps("evaluate") == critic_deps("evaluate_critics") == set(critic_dirs().values())


def test_every_scorer_offers_its_output():
    from pipeline.critics.scorer import SCORERS

    for s in CRITICS.values():
        assert callable(getattr(SCORERS[s.scorer], s.output)), s.name


def test_every_agent_method_needs_exactly_the_critics_the_registry_names():
    """make_agent's lookup asks for a critic where the registry lists the method, and only there (the agents
    themselves: tests/agents/test_registry.py)."""
    for s in CRITICS.values():
        assert set(s.agents) <= set(METHODS), s.name
    found = object()
    for method in METHODS:
        for s in CRITICS.values():
            if s.name in reads(method):
                with pytest.raises(ValueError, match=f"needs critics\\[{s.name!r}\\]"):
                    _critic({}, s.name, method)
            else:
                assert _critic({}, s.name, method) is None
            assert all(_critic({key: found}, s.name, method) is found for key in (s.name, *s.aliases))


def _string_constants(path: Path) -> set[str]:
    """String literals of a module, docstrings and other bare strings left out."""
    tree = ast.parse(path.read_text())
    bare = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)}
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)} - {
        n.value for n in ast.walk(tree) if id(n) in bare
    }


def test_no_other_file_spells_a_critics_identity():
    """The files that name an existing critic's directory, stage or reports (and, in code, its short name) are
    the ones a new critic would touch: they must be among NEW_CRITIC_FILES (at most 5)."""
    assert len(NEW_CRITIC_FILES) <= 5
    spelled: dict[str, set[str]] = {}
    for s in CRITICS.values():
        marks = {s.model_dir, s.stage, s.train_report, s.curves_dir, f"train_{s.short}"}
        exact = {s.short} - set(METHODS) - set(CRITICS)  # "dgap" is a method's and a critic's name too
        for f in [*REPO.glob("pipeline/**/*.py"), *REPO.glob("stages/*.py"), *REPO.glob("scripts/*.py")]:
            strings = _string_constants(f)
            inner = f.is_relative_to(REPO / "pipeline") or f.is_relative_to(REPO / "stages")
            if any(m in t for t in strings for m in marks) or (inner and exact & strings):
                spelled.setdefault(str(f.relative_to(REPO)), set()).add(s.name)
        for f in ("dvc.yaml", "params.yaml"):
            text = (REPO / f).read_text()
            if any(m in text for m in marks):
                spelled.setdefault(f, set()).add(s.name)
    assert set(spelled) <= set(NEW_CRITIC_FILES), spelled
    assert {"pipeline/critics/base.py", "dvc.yaml"} <= set(spelled)


class FakeScorer:
    def __init__(self, path, kind):
        self.path, self.kind, self.meta = Path(path), kind, {"backbone": "fake", "num_layers": 1, "train_rows": 3}

    def score(self, texts):
        return np.array([len(t) % 11 for t in texts], dtype=np.float64)


def test_a_new_critic_is_one_entry_of_the_registry(monkeypatch, tmp_path):
    """Registered in CRITICS alone, a critic of a new kind is trained, scored, evaluated and found by the agents
    with no other code changed; dvc.yaml (a file of NEW_CRITIC_FILES) then lacks its stage."""
    monkeypatch.setitem(base.CRITICS, DUMMY.name, DUMMY)
    assert kinds()[-1] == "novelty" and kind_spec("novelty") is DUMMY

    # the model: rows, labels and loss from the entry
    from pipeline.critics.training import critic_rows, labels_for, row_weights

    df = synthetic_frame(4, 1)
    assert len(critic_rows(df, "novelty")) == len(df) > len(critic_rows(df, "quality"))
    np.testing.assert_array_equal(labels_for(df, "novelty"), ((df["score"] - 2.0) / 4.0).to_numpy(np.float32))
    assert row_weights(df, "novelty", "verb") is None

    # the stage: its dirs, its params section, its reports
    spec = importlib.util.spec_from_file_location("train_critic_stage", REPO / "stages/train_critic.py")
    stage = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stage)
    calls = []
    monkeypatch.setattr(stage, "train_critic_flow", lambda *a: calls.append(a) or {})
    p = default_params()
    stage.body(p, "novelty")
    assert calls == [
        (
            "novelty",
            p.critics.quality,
            "data/critic_data",
            "models/cn",
            "reports/critic_cn_train.json",
            "reports/training/cn",
        )
    ]
    assert critic_dirs()["novelty"] == "models/cn" and "novelty" not in critic_dirs(tune=True)

    # the scorer: its meta is accepted, and a stale one names its stage
    from pipeline.critics.encoding import INPUT_FORMAT
    from pipeline.critics.network import ARCHITECTURE, META_FILE
    from pipeline.critics.scorer import SCORERS, read_meta
    from pipeline.text import CRITIC_RENDERING_VERSION, RenderingMismatch

    meta = {"kind": "novelty", "rendering_version": CRITIC_RENDERING_VERSION, "architecture": ARCHITECTURE}
    (tmp_path / META_FILE).write_text(json.dumps({**meta, "input_format": INPUT_FORMAT}))
    assert read_meta(tmp_path)["kind"] == "novelty" and SCORERS[DUMMY.scorer].__name__ == "QualityScorer"
    (tmp_path / META_FILE).write_text(json.dumps({**meta, "input_format": "old"}))
    with pytest.raises(RenderingMismatch, match="`dvc repro train_critic@cn`"):
        read_meta(tmp_path)

    # the evaluation: its entry under its short name, on every row and on the feasible ones
    from pipeline.critics.evaluation import evaluate_critics, evaluate_regressor

    test = synthetic_frame(6, 2, "novel_scenes")
    report = evaluate_critics({"novelty": "models/cn"}, {"novel_scenes": test}, load=lambda d: FakeScorer(d, "novelty"))
    entry = report["splits"]["novel_scenes"]["cn"]
    assert {k: v for k, v in entry.items() if k != "feasible_rows"} == evaluate_regressor(
        FakeScorer("x", "novelty"), test
    )
    assert entry["feasible_rows"]["n"] == int((test.feasible == 1).sum())
    assert set(report["critics"]) == {"cn"}

    # the agents: found under its name or alias
    found = object()
    assert _critic({"c_n": found}, "novelty", "ddcg") is found

    # dvc.yaml is not derived: the consistency test above now asks for its foreach entry
    missing = {k: v for k, v in foreach_of_registry().items() if k not in dvc_foreach()}
    assert missing == {"cn": {"critic": "novelty", "params": "critics.quality"}}
