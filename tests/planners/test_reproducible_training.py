"""The same params give the same checkpoint bytes: a tiny planner trained in two fresh processes that differ
in string hashing (PYTHONHASHSEED) and in torch's thread count at start comes out byte-identical, meta included,
so DVC hashes the directory alike and a retrain to the same weights reruns nothing downstream."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

TRAIN = """
import sys, torch
torch.set_num_threads(int(sys.argv[2]))  # what the machine would give; training must not depend on it
from pipeline.planners.local import PromptFormat, demonstrations, train_local_planner
from tests.fixtures import kitchen_episode
from tests.params_helpers import section
episodes = [kitchen_episode(1, "a"), kitchen_episode(2, "b"), kitchen_episode(1, "c", into="table")]
params = section("planner.local", n_layer=1, n_head=2, n_embd=32, epochs=2, batch_size=4, max_length=256,
                 dropout=0.1, learning_rate=3e-3)
examples = demonstrations(episodes, PromptFormat.from_params(params))
train_local_planner(examples, examples[:4], params, sys.argv[1])
"""


def _train(out: Path, hash_seed: str, threads: int) -> dict[str, str]:
    env = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONPATH": str(REPO)}
    subprocess.run([sys.executable, "-c", TRAIN, str(out), str(threads)], cwd=REPO, env=env, check=True, timeout=300)
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in out.iterdir()}


def test_tiny_planner_trains_to_the_same_bytes_twice(tmp_path):
    a = _train(tmp_path / "a", "1", 1)
    b = _train(tmp_path / "b", "2", 2)
    assert {"model.safetensors", "tokenizer.json", "planner_meta.json"} <= set(a)
    assert a == b
