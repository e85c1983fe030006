"""pipeline.paths names what dvc.yaml lists: each of its paths is a dep or out of a stage (or the folder of some),
and the stage scripts spell none of them themselves."""

import ast
from pathlib import Path

from pipeline import dvc_stages, paths

REPO = Path(__file__).resolve().parents[2]
PATHS = {k: v for k, v in vars(paths).items() if k.isupper()}


def listed() -> set[Path]:
    out = set()
    for stage in dvc_stages.load(REPO / "dvc.yaml").values():
        for section in ("deps", "outs", "metrics", "plots"):
            out |= {Path(d if isinstance(d, str) else next(iter(d))) for d in stage.get(section, [])}
    return out


def test_every_path_is_a_dep_or_an_out_in_dvc_yaml():
    files = listed()
    unlisted = {k: v for k, v in PATHS.items() if not any(Path(v) == f or Path(v) in f.parents for f in files)}
    assert PATHS and not unlisted, unlisted


def test_no_stage_script_spells_a_path_of_its_own():
    spelled = {}
    for f in sorted((REPO / "stages").glob("*.py")):
        strings = {n.value for n in ast.walk(ast.parse(f.read_text())) if isinstance(n, ast.Constant)}
        if hits := sorted(set(PATHS.values()) & strings):
            spelled[f.name] = hits
    assert not spelled, spelled
