"""Profiling the DVC stages (scripts/profile_stages.py): their order and commands from dvc.yaml, the tiny params
they run on, one cProfile file per stage summarised with pstats, and the markdown of reports/profile.md."""

from __future__ import annotations

import pstats
import re
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

from pipeline import dvc_stages
from pipeline.critics.base import CRITICS

# Overrides of params.yaml for minutes per stage on 2 cores; task_runner sequential: cProfile sees one process.
TINY_PARAMS: dict = {
    "episodes": {
        "n_train": 12,
        "n_validation": 6,
        "n_in_distribution": 3,
        "n_novel_scenes": 3,
        "n_novel_tasks": 3,
        "shortest_plan_episodes": 2,
        "shortest_plan_budget": 200,
    },
    "planner": {
        "local": {
            "epochs": 30.0,  # ~400 steps on 200 examples (one epoch: 13)
            "max_train_examples": 200,
            "dagger": {"validation_episodes": 2},
        },
        "program_writer": {"epochs": 2.0},
    },
    "synthesis": {"max_train_states": 40, "max_eval_states": 8},
    "critics": {
        section: {"epochs": 0.5, "max_train_rows": 64, "max_val_rows": 32}
        for section in dict.fromkeys(s.params for s in CRITICS.values())
    },
    "evaluation": {
        "episodes_per_split": 2,
        "validation_episodes": 3,
        "task_runner": "sequential",
        "workers": 1,
    },
}

# Left out of the cumulative table (not the self-time one): frames around the whole stage or every call, and imports.
WRAPPER_PATTERNS = (
    r"^~:0\(<built-in method builtins\.(exec|next|__import__)>\)$",
    r"^<frozen importlib\._bootstrap(_external)?>:",
    r"^importlib/__init__\.py:\d+\(import_module\)$",
    r":\d+\(<module>\)$",
    r"^contextlib\.py:",
    r"^stages/",
    r"^pipeline/orchestration\.py:",
    r"^prefect/",
)
# Fixed costs of every stage, each one function's cumulative time (pstats counts a recursive one's outermost call).
OVERHEADS = {
    "imports": r"^<frozen importlib\._bootstrap>:\d+\(_find_and_load\)$",
    "waiting for Prefect's ephemeral server to start": r"^prefect/server/api/server\.py:\d+\(start\)$",
}


@dataclass(frozen=True)
class Stage:
    name: str
    cmd: str
    deps: tuple[str, ...]
    outs: tuple[str, ...]  # outs, metrics and plots: every path the stage writes that another may read


def _paths(entries) -> tuple[str, ...]:
    return tuple(e if isinstance(e, str) else next(iter(e)) for e in entries or [])


def _covers(out: str, dep: str) -> bool:
    return dep == out or dep.startswith(out.rstrip("/") + "/")


def load_stages(dvc_yaml: str | Path) -> list[Stage]:
    """dvc.yaml's stages in DAG order: a stage comes after every stage whose outputs it reads; otherwise
    in the file's order."""
    raw = dvc_stages.load(dvc_yaml)
    stages = [
        Stage(
            name,
            st["cmd"],
            _paths(st.get("deps")),
            _paths(st.get("outs")) + _paths(st.get("metrics")) + _paths(st.get("plots")),
        )
        for name, st in raw.items()
    ]
    needs = {
        s.name: {p.name for p in stages if p is not s and any(_covers(o, d) for o in p.outs for d in s.deps)}
        for s in stages
    }
    ordered: list[Stage] = []
    while len(ordered) < len(stages):
        done = {s.name for s in ordered}
        ready = [s for s in stages if s.name not in done and needs[s.name] <= done]
        if not ready:
            raise ValueError(f"{dvc_yaml}: a cycle among {sorted(set(needs) - done)}")
        ordered.append(ready[0])
    return ordered


def upstream(stages: list[Stage], names: set[str]) -> set[str]:
    """`names` and every stage they read from, transitively."""
    by_name = {s.name: s for s in stages}
    found, todo = set(), list(names)
    while todo:
        name = todo.pop()
        if name in found:
            continue
        found.add(name)
        todo += [p.name for p in stages if any(_covers(o, d) for o in p.outs for d in by_name[name].deps)]
    return found


def profiled_command(cmd: str, prof_path: str | Path, python: str = sys.executable) -> list[str]:
    """A stage's `python script args` as `python -m cProfile -o prof_path script args`."""
    argv = shlex.split(cmd)
    if not argv or argv[0] not in ("python", "python3"):
        raise ValueError(f"not a python command: {cmd!r}")
    return [python, "-m", "cProfile", "-o", str(prof_path), *argv[1:]]


def last_line(text: str, limit: int = 300) -> str:
    """The last non-blank line of a failed stage's output: its exception, for the report's table."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1][:limit] if lines else "(no output)"


def merge(base: dict, overrides: dict) -> dict:
    out = dict(base)
    for key, value in overrides.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def flatten(overrides: dict, prefix: str = "") -> dict[str, object]:
    """Nested overrides as dotted keys: {"a": {"b": 1}} -> {"a.b": 1}."""
    flat = {}
    for key, value in overrides.items():
        if isinstance(value, dict):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def lookup(raw: dict, dotted: str):
    node = raw
    for key in dotted.split("."):
        node = node[key]
    return node


def function_label(key: tuple[str, int, str], roots: tuple[str, ...] = ()) -> str:
    """pstats' (file, line, function) with the file relative to a workspace root or to site-packages / the
    standard library, so the table names `pipeline/x.py:12(f)` and `torch/nn/modules/module.py:1(f)`."""
    filename, line, func = key
    if filename == "~":
        return f"~:0({func})"
    for root in roots:
        root = root.rstrip("/") + "/"
        if filename.startswith(root):
            filename = filename[len(root) :]
            break
    else:
        filename = re.sub(r"^.*/(?:site|dist)-packages/", "", filename)
        filename = re.sub(r"^.*/lib/python3\.\d+/", "", filename)
    return f"{filename}:{line}({func})"


@dataclass(frozen=True)
class Row:
    function: str
    calls: int  # every call, recursive ones included
    primitive_calls: int
    self_s: float
    cum_s: float
    self_share: float  # of the stage's profiled time
    cum_share: float


@dataclass
class Summary:
    total_s: float  # profiled time: the sum of every function's self time
    by_cumulative: list[Row] = field(default_factory=list)
    by_self: list[Row] = field(default_factory=list)
    overheads: dict[str, float] = field(default_factory=dict)  # OVERHEADS' name -> cumulative seconds


def summarise(prof_path: str | Path, top: int = 15, roots: tuple[str, ...] = (), hide=WRAPPER_PATTERNS) -> Summary:
    """The top `top` functions of a cProfile file by cumulative time (without the `hide` wrapper frames) and by
    self time, each with its share of the profiled total."""
    stats = pstats.Stats(str(prof_path))
    total = stats.total_tt
    rows = []
    for key, (cc, nc, tt, ct, _callers) in stats.stats.items():
        rows.append(
            Row(function_label(key, roots), nc, cc, tt, ct, tt / total if total else 0.0, ct / total if total else 0.0)
        )
    hidden = [re.compile(p) for p in hide]
    by_cum = sorted((r for r in rows if not any(h.search(r.function) for h in hidden)), key=lambda r: -r.cum_s)
    by_self = sorted(rows, key=lambda r: -r.self_s)
    overheads = {}
    for name, pattern in OVERHEADS.items():
        matched = [r.cum_s for r in rows if re.search(pattern, r.function)]
        if matched:
            overheads[name] = max(matched)
    return Summary(total, by_cum[:top], by_self[:top], overheads)


@dataclass
class StageResult:
    stage: Stage
    wall_s: float | None = None
    summary: Summary | None = None
    error: str | None = None  # the last line of the stage's error output, or why it did not run


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _calls(r: Row) -> str:
    return str(r.calls) if r.calls == r.primitive_calls else f"{r.calls}/{r.primitive_calls}"


def _table(rows: list[Row], first: str) -> list[str]:
    if first == "cumulative":
        head = "| # | function | calls | cumulative s | cumulative share | self s | self share |"
        cells = lambda r: (r.cum_s, r.cum_share, r.self_s, r.self_share)  # noqa: E731
    else:
        head = "| # | function | calls | self s | self share | cumulative s | cumulative share |"
        cells = lambda r: (r.self_s, r.self_share, r.cum_s, r.cum_share)  # noqa: E731
    lines = [head, "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        a, a_share, b, b_share = cells(r)
        lines.append(
            f"| {i} | `{_cell(r.function)}` | {_calls(r)} | {a:.2f} | {a_share:.1%} | {b:.2f} | {b_share:.1%} |"
        )
    return lines


def render(
    results: list[StageResult],
    commit: str,
    config: list[tuple[str, object, object]],
    top: int,
    command: str,
    notes: list[str] = (),
) -> str:
    """reports/profile.md. config: (dotted param, params.yaml's value, the value used here)."""
    lines = [
        "# Where each stage spends its time (cProfile, a small config)",
        "",
        f"Commit `{commit}`; `{command}`.",
        "",
        "**A small config, not the full run.** Every stage ran once, in DAG order, in a fresh copy of the",
        "repository (no data or models from an earlier run) on the tiny params below, each in its own process",
        "under `python -m cProfile`. The absolute times are those of this small run, not of `dvc repro` with",
        "params.yaml: read the shares, a function's share of its stage's profiled time (the sum of every",
        "function's self time in the stage's main process; worker processes and threads are not profiled).",
        "Wall time is the stage's process under the profiler, imports and Prefect's start-up included.",
        "The cumulative tables leave out the frames that hold the whole stage or sit on every call path (the",
        "stage script, `run_stage`, Prefect's engine, `exec`, `next`, context managers) and imports, whose total",
        "is given above each table (`WRAPPER_PATTERNS` in pipeline/profiling.py); the self-time tables list",
        "every function.",
        "",
        *[line for n in notes for line in (n, "")],
        "## Config (overrides of params.yaml)",
        "",
        "| param | params.yaml | here |",
        "|---|---|---|",
        *[f"| `{k}` | {_cell(str(a))} | {_cell(str(b))} |" for k, a, b in config],
        "",
        "## Stages",
        "",
        "| stage | command | wall s | profiled s | status |",
        "|---|---|---|---|---|",
    ]
    for res in results:
        wall = "" if res.wall_s is None else f"{res.wall_s:.1f}"
        prof = "" if res.summary is None else f"{res.summary.total_s:.1f}"
        status = "ok" if res.error is None else f"failed: {_cell(res.error)}"
        lines.append(f"| {res.stage.name} | `{_cell(res.stage.cmd)}` | {wall} | {prof} | {status} |")
    for res in results:
        lines += ["", f"## {res.stage.name}", "", f"`{res.stage.cmd}`"]
        if res.wall_s is not None:
            profiled = "" if res.summary is None else f", {res.summary.total_s:.1f} s profiled"
            lines[-1] += f": {res.wall_s:.1f} s wall under the profiler{profiled}."
        if res.error is not None:
            lines += ["", f"Failed: `{_cell(res.error)}`"]
        if res.summary is not None and res.summary.overheads:
            parts = [f"{name} {t:.1f} s ({t / res.summary.total_s:.1%})" for name, t in res.summary.overheads.items()]
            lines += ["", "Of the profiled time: " + "; ".join(parts) + "."]
        if res.summary is not None:
            lines += ["", f"Top {top} by cumulative time:", "", *_table(res.summary.by_cumulative, "cumulative")]
            lines += ["", f"Top {top} by self time:", "", *_table(res.summary.by_self, "self")]
    return "\n".join(lines) + "\n"
