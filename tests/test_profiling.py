"""pipeline.profiling: the stage order and commands of dvc.yaml, a pstats summary of a known profile, the markdown."""

import cProfile
import re
import sys
from pathlib import Path

import pytest
import yaml

from pipeline import dvc_stages
from pipeline.config import parse_params
from pipeline.profiling import (
    TINY_PARAMS,
    WRAPPER_PATTERNS,
    Stage,
    StageResult,
    flatten,
    function_label,
    last_line,
    load_stages,
    lookup,
    merge,
    profiled_command,
    render,
    summarise,
    upstream,
)

REPO = Path(__file__).resolve().parents[1]


def slow_helper() -> int:
    n = 0
    for i in range(300_000):  # bytecode only, no calls: the time is the helper's own, not a builtin's
        n += i
    return n


def cheap_helper() -> int:
    return 1


def countdown(n: int) -> int:
    return 0 if n == 0 else countdown(n - 1)


def workload() -> None:
    for _ in range(3):
        slow_helper()
    cheap_helper()
    countdown(3)


@pytest.fixture(scope="module")
def profile(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("prof") / "workload.prof"
    prof = cProfile.Profile()
    prof.runcall(workload)
    prof.dump_stats(str(path))
    return path


def _row(rows, func: str):
    found = [r for r in rows if r.function.endswith(f"({func})")]
    assert len(found) == 1, [r.function for r in rows]
    return found[0]


def test_summary_counts_ranks_and_shares(profile):
    s = summarise(profile, top=50, roots=(str(REPO),), hide=())
    slow, cheap = _row(s.by_cumulative, "slow_helper"), _row(s.by_cumulative, "cheap_helper")
    assert slow.function.startswith("tests/test_profiling.py:")
    assert slow.calls == slow.primitive_calls == 3 and cheap.calls == 1
    assert s.by_cumulative.index(slow) < s.by_cumulative.index(cheap)
    assert s.by_self.index(_row(s.by_self, "slow_helper")) < s.by_self.index(_row(s.by_self, "cheap_helper"))
    assert slow.self_s > 0.9 * slow.cum_s > 0
    assert slow.cum_share == pytest.approx(slow.cum_s / s.total_s)
    assert slow.self_share == pytest.approx(slow.self_s / s.total_s)
    assert _row(s.by_cumulative, "workload").cum_share == pytest.approx(1.0, abs=0.02)
    assert sum(r.self_share for r in s.by_self) == pytest.approx(1.0, abs=0.01)  # every function is listed
    down = _row(s.by_self, "countdown")
    assert (down.calls, down.primitive_calls) == (4, 1)  # recursive calls counted apart
    assert [r.cum_s for r in s.by_cumulative] == sorted((r.cum_s for r in s.by_cumulative), reverse=True)


def test_top_and_hide(profile):
    s = summarise(profile, top=2, hide=(r"\(workload\)$",))
    assert len(s.by_cumulative) == 2 and len(s.by_self) == 2
    assert not any(r.function.endswith("(workload)") for r in s.by_cumulative)
    assert _row(s.by_cumulative, "slow_helper")  # the largest once the wrapper is gone
    full = summarise(profile, top=50, hide=(r"\(workload\)$",))
    assert _row(full.by_self, "workload")  # hidden from the cumulative table only


@pytest.mark.parametrize(
    "label, hidden",
    [
        ("~:0(<built-in method builtins.exec>)", True),
        ("~:0(<built-in method builtins.next>)", True),
        ("<frozen importlib._bootstrap>:1165(_find_and_load)", True),
        ("torch/__init__.py:1(<module>)", True),
        ("contextlib.py:132(__enter__)", True),
        ("stages/train_critic.py:23(body)", True),
        ("pipeline/orchestration.py:38(run_stage)", True),
        ("prefect/flow_engine.py:2321(run_flow_sync)", True),
        ("pipeline/tasks/flow.py:233(build_episodes_flow)", False),
        ("pipeline/module.py:10(f)", False),
        ("~:0(<built-in method time.sleep>)", False),
        ("transformers/trainer.py:1465(train)", False),
    ],
)
def test_wrapper_patterns(label, hidden):
    assert any(re.search(p, label) for p in WRAPPER_PATTERNS) == hidden


def test_imports_overhead(tmp_path, monkeypatch):
    (tmp_path / "slow_import_mod.py").write_text(
        "import time\nend = time.perf_counter() + 0.1\nwhile time.perf_counter() < end:\n    pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "slow_import_mod", raising=False)
    prof = cProfile.Profile()
    prof.runcall(lambda: __import__("slow_import_mod"))
    prof.dump_stats(str(tmp_path / "imp.prof"))
    s = summarise(tmp_path / "imp.prof")
    assert s.overheads["imports"] >= 0.1
    assert "waiting for Prefect's ephemeral server to start" not in s.overheads


def test_function_label():
    assert function_label(("/w/pipeline/x.py", 3, "f"), roots=("/w",)) == "pipeline/x.py:3(f)"
    assert function_label(("/v/lib/python3.11/site-packages/torch/a.py", 9, "g")) == "torch/a.py:9(g)"
    assert function_label(("/usr/lib/python3.11/json/decoder.py", 1, "h")) == "json/decoder.py:1(h)"
    assert function_label(("~", 0, "<built-in method time.sleep>")) == "~:0(<built-in method time.sleep>)"


def test_render(profile):
    ok = StageResult(Stage("train_planner", "python stages/train_planner.py", (), ()), 12.5, summarise(profile))
    bad = StageResult(Stage("tune", "python stages/tune.py", (), ()), 3.0, None, "ValueError: a | b")
    md = render([ok, bad], "abc1234", [("planner.local.epochs", 12.0, 1.0)], 15, "python scripts/profile_stages.py")
    assert "abc1234" in md and "small config" in md
    assert "| `planner.local.epochs` | 12.0 | 1.0 |" in md
    assert "| train_planner | `python stages/train_planner.py` | 12.5 |" in md
    assert "| tune | `python stages/tune.py` | 3.0 |  | failed: ValueError: a \\| b |" in md
    section = md[md.index("## train_planner") : md.index("## tune")]
    cum = section[section.index("by cumulative") : section.index("by self")]
    assert cum.index("(slow_helper)") < cum.index("(cheap_helper)")
    slow_line = next(ln for ln in cum.splitlines() if "(slow_helper)" in ln)
    assert slow_line.split(" | ")[2] == "3"  # the calls column
    assert "| 4/1 |" in md  # countdown: all calls / primitive calls


def test_stage_order_and_commands_of_dvc_yaml():
    stages = load_stages(REPO / "dvc.yaml")
    names = [s.name for s in stages]
    assert set(names) == set(dvc_stages.load(REPO / "dvc.yaml"))
    assert names[0] == "build_episodes" and names[-1] == "report"
    for i, st in enumerate(stages):  # every producer of a dep comes first
        for other in stages[i + 1 :]:
            assert not any(d == o or d.startswith(o + "/") for o in other.outs for d in st.deps), (st.name, other.name)
    assert (
        names.index("train_planner") < names.index("synthesize") < names.index("train_critic@cf") < names.index("tune")
    )
    assert names.index("tune") < names.index("evaluate") < names.index("report")
    by_name = {s.name: s for s in stages}
    assert by_name["synthesize_test"].cmd == "python stages/synthesize.py test"
    assert "reports/tuning.json" in by_name["tune"].outs  # a metrics file evaluate reads
    argv = profiled_command(by_name["train_critic@cf"].cmd, "/tmp/x.prof", python="py")
    assert argv == ["py", "-m", "cProfile", "-o", "/tmp/x.prof", "stages/train_critic.py", "feasibility"]
    assert upstream(stages, {"train_critic@cf"}) == {"train_critic@cf", "synthesize", "train_planner", "build_episodes"}
    assert {"build_test_episodes", "synthesize_test", "train_critic@cq", "train_critic@dgap"} <= upstream(
        stages, {"evaluate_critics"}
    )


def test_stage_order_follows_deps_not_the_file(tmp_path):
    dvc = {
        "stages": {
            "b": {"cmd": "python b.py", "deps": ["data/a/x.parquet"], "outs": ["data/b"]},
            "c": {"cmd": "python c.py", "deps": ["reports/a.json"]},
            "a": {"cmd": "python a.py", "outs": ["data/a"], "metrics": [{"reports/a.json": {"cache": False}}]},
        }
    }
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump(dvc, sort_keys=False))
    assert [s.name for s in load_stages(tmp_path / "dvc.yaml")] == ["a", "b", "c"]


def test_tiny_params_are_valid_overrides():
    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    for key in flatten(TINY_PARAMS):
        lookup(raw, key)  # a typo'd key fails here, not after the first stage ran
    tiny = parse_params(merge(raw, TINY_PARAMS), "tiny")
    assert tiny.evaluation.task_runner == "sequential" and tiny.planner.local.epochs == 30.0
    assert tiny.critics.dgap.max_train_rows == 64 and tiny.episodes.n_train == 12
    assert raw["planner"]["local"]["epochs"] != 30.0  # merge copies, it does not write into params.yaml's dict


def test_last_line():
    assert last_line("Traceback (most recent call last):\n  x\nValueError: boom\n\n") == "ValueError: boom"
    assert last_line("") == "(no output)"
