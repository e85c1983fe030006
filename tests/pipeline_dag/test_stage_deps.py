"""Each stage's deps in dvc.yaml cover every pipeline/ module its script imports, transitively (with ast),
so an edit to any code a stage runs marks that stage stale."""

import ast
from pathlib import Path

import pytest

from pipeline import dvc_stages

REPO = Path(__file__).resolve().parents[2]


def module_file(name: str) -> Path | None:
    p = REPO / Path(*name.split("."))
    if (p / "__init__.py").exists():
        return p / "__init__.py"
    return p.with_suffix(".py") if p.with_suffix(".py").exists() else None


def imported_modules(path: Path) -> set[str]:
    """pipeline.* modules named by the imports of one file (`from pipeline.x import y` counts y when it is a module)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "pipeline"}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "pipeline":
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names if module_file(f"{node.module}.{a.name}")}
    return out


def import_closure(script: Path) -> set[Path]:
    """Every pipeline/ file a script runs: the modules it imports, their packages' __init__, and so on."""
    seen, todo = set(), [script]
    while todo:
        for name in imported_modules(todo.pop()):
            parts = name.split(".")
            for k in range(1, len(parts) + 1):
                f = module_file(".".join(parts[:k]))
                if f is not None and f not in seen:
                    seen.add(f)
                    todo.append(f)
    return seen


def runs_code(f: Path) -> bool:
    """False for a module that is only a docstring (a package's __init__): editing it changes no result."""
    body = ast.parse(f.read_text()).body
    return any(not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)) for n in body)


def covered(f: Path, deps: list[str]) -> bool:
    rel = f.relative_to(REPO)
    return any(rel == Path(d) or Path(d) in rel.parents for d in deps)


def stages() -> dict:
    return dvc_stages.load(REPO / "dvc.yaml")


def test_every_imported_module_is_a_dep_of_its_stage():
    missing = {}
    for name, stage in stages().items():
        script = REPO / stage["cmd"].split()[1]
        deps = [d if isinstance(d, str) else next(iter(d)) for d in stage["deps"]]
        assert str(script.relative_to(REPO)) in deps, f"{name}: its own script is not a dep"
        lost = sorted(str(f.relative_to(REPO)) for f in import_closure(script) if runs_code(f) and not covered(f, deps))
        if lost:
            missing[name] = lost
    assert not missing, f"stages that run modules they do not list as deps: {missing}"


def test_closure_follows_imports_transitively():
    # build_episodes imports pipeline.tasks.flow, which imports the simulator wrapper: both must be found
    found = {str(f.relative_to(REPO)) for f in import_closure(REPO / "stages/build_episodes.py")}
    assert {"pipeline/tasks/flow.py", "pipeline/env/environment.py", "pipeline/config.py"} <= found
    assert "pipeline/agents/ddcg.py" not in found


def test_docstring_only_modules_run_no_code():
    assert not runs_code(REPO / "pipeline/__init__.py")
    assert not runs_code(REPO / "pipeline/agents/__init__.py")
    assert runs_code(REPO / "pipeline/env/__init__.py")


def test_covered_needs_the_file_or_a_folder_above_it():
    f = REPO / "pipeline/env/observation.py"
    assert covered(f, ["pipeline/env"]) and covered(f, ["pipeline/env/observation.py"])
    assert not covered(f, ["pipeline/envs", "pipeline/env/parser.py", "pipeline/tasks"])


def test_the_stages_read_without_dvc_are_dvcs_own():
    """pipeline.dvc_stages expands dvc.yaml's foreach as DVC does: the same names, commands, deps and outs."""
    repo = pytest.importorskip("dvc.repo")
    with repo.Repo(str(REPO)) as dvc:
        theirs = {
            s.addressing: (s.cmd, {str(d.def_path) for d in s.deps}, [str(o.def_path) for o in s.outs])
            for s in dvc.index.stages
        }
    ours = {}
    for name, st in stages().items():
        deps = {d if isinstance(d, str) else next(iter(d)) for d in st.get("deps", [])}
        outs = [o if isinstance(o, str) else next(iter(o)) for k in ("outs", "metrics", "plots") for o in st.get(k, [])]
        ours[name] = (st["cmd"], deps | ({"params.yaml"} if st.get("params") else set()), outs)
    assert list(ours) == list(theirs)
    assert ours == theirs
