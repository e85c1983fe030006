"""dvc.yaml's stages as DVC names them, for the scripts and tests that read the file without DVC: a `foreach`
group `g` over a dict becomes one stage `g@<key>` per key, its `do` body with `${key}`, `${item}` and
`${item.<field>}` filled in (tests/pipeline_dag/test_stage_deps.py checks the names against `dvc stage list`)."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

_EXPR = re.compile(r"\$\{\s*([^}]*?)\s*\}")


def load(dvc_yaml: str | Path) -> dict[str, dict]:
    """{stage name: its definition}, in the file's order, foreach groups expanded."""
    return expand(yaml.safe_load(Path(dvc_yaml).read_text())["stages"])


def expand(raw: dict) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for name, stage in raw.items():
        if "matrix" in stage:
            raise ValueError(f"stage {name!r}: matrix stages are not supported here")
        if "foreach" not in stage:
            out[name] = stage
            continue
        items = stage["foreach"]
        if isinstance(items, list) and all(isinstance(i, (str, int)) for i in items):
            items = {str(i): i for i in items}
        if not isinstance(items, dict):
            raise ValueError(f"stage {name!r}: foreach must be a dict, or a list of strings or numbers")
        for key, item in items.items():
            out[f"{name}@{key}"] = _fill(stage["do"], {"key": key, "item": item}, name)
    return out


def _fill(node, context: dict, stage: str):
    if isinstance(node, dict):
        return {_fill(k, context, stage): _fill(v, context, stage) for k, v in node.items()}
    if isinstance(node, list):
        return [_fill(v, context, stage) for v in node]
    if not isinstance(node, str):
        return node
    whole = _EXPR.fullmatch(node)
    if whole:
        return _lookup(whole.group(1), context, stage)
    return _EXPR.sub(lambda m: str(_lookup(m.group(1), context, stage)), node)


def _lookup(expr: str, context: dict, stage: str):
    head, *fields = expr.split(".")
    if head not in context:
        raise ValueError(f"stage {stage!r}: ${{{expr}}} is neither ${{key}} nor ${{item...}}")
    value = context[head]
    for f in fields:
        value = value[f]
    return value
