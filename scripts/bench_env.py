"""Environment speed: wrapper steps/s against the raw executor's in the same run, with the simulator's own code
for the hot spots that pipeline.env.fast_simulator replaces and with the fast paths, and resets/s.

Writes reports/env_speed.json. Usage: python scripts/bench_env.py [--apartment PATH] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from virtualhome_eval.simulation.evolving_graph.environment import EnvironmentGraph, EnvironmentState  # noqa: E402
from virtualhome_eval.simulation.evolving_graph.execution import ScriptExecutor  # noqa: E402
from virtualhome_eval.simulation.evolving_graph.scripts import Script, parse_script_line  # noqa: E402

from pipeline.env import VirtualHomeEnv, fast_simulator  # noqa: E402
from pipeline.env import environment, graph_io, resources  # noqa: E402
from pipeline.env.graph_io import load_graph  # noqa: E402

# A loop that returns to its start state, mixing successes and failures.
LOOP = [
    "[WALK] <microwave> (297)",
    "[OPEN] <microwave> (297)",
    "[OPEN] <microwave> (297)",
    "[CLOSE] <microwave> (297)",
    "[SWITCHON] <microwave> (297)",
    "[SWITCHOFF] <microwave> (297)",
    "[GRAB] <microwave> (297)",
    "[WALK] <bathroom> (1)",
]


def bench_raw(path: Path, repeats: int) -> float:
    graph = EnvironmentGraph(load_graph(path))
    executor = ScriptExecutor(graph, resources.name_equivalence())
    state = EnvironmentState(graph, resources.name_equivalence(), instance_selection=True)
    scripts = [Script([parse_script_line(line, 0)]) for line in LOOP]
    start = time.perf_counter()
    for _ in range(repeats):
        for script in scripts:
            ok, state = executor.execute_one_step(script, state)
    return repeats * len(LOOP) / (time.perf_counter() - start)


def bench_wrapper(path: Path, repeats: int) -> float:
    env = VirtualHomeEnv()
    env.reset(path)
    start = time.perf_counter()
    for _ in range(repeats):
        for line in LOOP:
            env.step(line)
    return repeats * len(LOOP) / (time.perf_counter() - start)


def bench_resets(path: Path, n: int) -> tuple[float, float]:
    env = VirtualHomeEnv()
    environment._graph_for_file.cache_clear()  # cold: parse the JSON and build the graph again
    graph_io._load_file.cache_clear()
    start = time.perf_counter()
    env.reset(path)
    cold = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(n):
        env.reset(path)
    return 1.0 / cold, n / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--apartment",
        default=str(Path(__file__).resolve().parents[2] / "shared/virtualhome/scenes/TrimmedTestScene1_graph.json"),
    )
    ap.add_argument("--repeats", type=int, default=150)
    ap.add_argument("--out", default="reports/env_speed.json")
    args = ap.parse_args()
    path = Path(args.apartment)
    bench_raw(path, 5), bench_wrapper(path, 5)  # warm up caches and imports
    raw = bench_raw(path, args.repeats)
    wrapped = bench_wrapper(path, args.repeats)
    fast_simulator.uninstall()
    own_raw, own_wrapped = bench_raw(path, args.repeats), bench_wrapper(path, args.repeats)
    fast_simulator.install()
    cold, warm = bench_resets(path, 200)
    out = {
        "apartment": path.name,
        "actions_per_loop": len(LOOP),
        "loops": args.repeats,
        "raw_executor_steps_per_s": round(raw, 1),
        "wrapper_steps_per_s": round(wrapped, 1),
        "wrapper_to_raw_ratio": round(wrapped / raw, 3),
        "raw_ms_per_step": round(1000 / raw, 3),
        "wrapper_ms_per_step": round(1000 / wrapped, 3),
        "simulator_own_code": {
            "raw_executor_steps_per_s": round(own_raw, 1),
            "wrapper_steps_per_s": round(own_wrapped, 1),
        },
        "fast_paths_speedup_raw": round(raw / own_raw, 2),
        "fast_paths_speedup_wrapper": round(wrapped / own_wrapped, 2),
        "resets_per_s_cold": round(cold, 1),
        "resets_per_s_cached": round(warm, 1),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
