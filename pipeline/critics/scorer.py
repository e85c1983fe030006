"""Loading a trained critic for online planning: packed, batched scoring, a cache keyed by input text,
optional int8 Linear layers (per-token, `pipeline.critics.quantization`), and clear errors for missing,
corrupt or mismatched checkpoints.

    cf = load_critic("models/cf")     # -> FeasibilityScorer (p_feasible), a FeasibilityCritic
    cq = load_critic("models/cq")     # -> QualityScorer (score), a QualityCritic; also DGAP (models/dgap)
    cf.p_feasible(texts); cq.score(texts)   # uncached texts sharing a state are packed (encoding.encode);
                                            # one forward pass per `batch_size` candidates
"""

from __future__ import annotations

import json
from collections import OrderedDict
from pathlib import Path

import numpy as np

from pipeline.critics.base import kind_spec, kinds
from pipeline.critics.encoding import (  # first: it sets OMP_WAIT_POLICY before torch loads
    INPUT_FORMAT,
    MAX_PACK_CANDIDATES,
    check_positions,
    collate_packs,
    encode,
)
from pipeline.critics.network import ARCHITECTURE, HEAD_FILE, META_FILE, CandidatePooledCritic
from pipeline.critics.quantization import quantize_int8
from pipeline.text import CRITIC_RENDERING_VERSION, RenderingMismatch, check_rendering

WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")

# load_critic's defaults, for a caller outside the pipeline (tests, scripts, a notebook): the library's own, fp32
# scoring, not read from params.yaml nor kept in step with it. The pipeline (runner.components, the critics'
# evaluation flow) loads through load_critic_from_params, with params' critics.scoring, and relies on none of these.
LIBRARY_BATCH_SIZE = 64
LIBRARY_CACHE_SIZE = 100_000


class CriticLoadError(ValueError):
    """A critic directory that exists but cannot be used (bad meta, corrupt weights, wrong files)."""


def read_meta(path: str | Path) -> dict:
    """The checkpoint's critic_meta.json, checked: present, JSON, a known kind, the current text rendering."""
    d = Path(path)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: critic checkpoint directory not found (train it first: `dvc repro`)")
    meta_path = d / META_FILE
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path}: critic meta file not found; {d} is not a trained critic")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CriticLoadError(f"{meta_path}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("kind") not in kinds():
        found = meta.get("kind") if isinstance(meta, dict) else meta
        raise CriticLoadError(f"{meta_path}: 'kind' must be one of {kinds()}, found {found!r}")
    check_rendering(meta.get("rendering_version"), f"critic {d}", CRITIC_RENDERING_VERSION)
    if meta.get("architecture") != ARCHITECTURE:
        raise CriticLoadError(
            f"{meta_path}: architecture {meta.get('architecture')!r}, this code reads {ARCHITECTURE!r} (retrain it)"
        )
    if meta.get("input_format") != INPUT_FORMAT:
        raise RenderingMismatch(
            f"critic {d} was trained on input format {meta.get('input_format')!r}, "
            f"this code encodes {INPUT_FORMAT!r}: retrain it (`dvc repro {kind_spec(meta['kind']).stage}`)"
        )
    return meta


def _weights_file(d: Path) -> Path:
    for name in WEIGHT_FILES:
        if (d / name).is_file():
            return d / name
    raise FileNotFoundError(f"{d / WEIGHT_FILES[0]}: critic weights file not found")


def _load_model(d: Path, kind: str, max_length: int):
    from safetensors.torch import load_file
    from transformers import AutoModel, AutoTokenizer
    from transformers.utils import logging as hf_logging

    config = d / "config.json"
    if not config.is_file():
        raise FileNotFoundError(f"{config}: critic model config not found")
    try:
        json.loads(config.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CriticLoadError(f"{config}: critic model config is not valid JSON ({e})") from None
    weights = _weights_file(d)
    if weights.suffix == ".safetensors":
        _check_safetensors(weights)
    head_path = d / HEAD_FILE
    if not head_path.is_file():
        raise FileNotFoundError(f"{head_path}: critic output layer not found")
    _check_safetensors(head_path)
    verbosity = hf_logging.get_verbosity()
    hf_logging.set_verbosity_error()
    try:
        encoder = AutoModel.from_pretrained(str(d), local_files_only=True)
    except Exception as e:
        raise CriticLoadError(f"{weights}: critic weights could not be loaded ({type(e).__name__}: {e})") from None
    finally:
        hf_logging.set_verbosity(verbosity)
    model = CandidatePooledCritic(encoder, kind)
    try:
        check_positions(encoder.config, max_length, f"critic {d}")
    except ValueError as e:
        raise CriticLoadError(str(e)) from None
    try:
        model.head.load_state_dict(load_file(str(head_path)))
    except Exception as e:
        raise CriticLoadError(f"{head_path}: does not fit this encoder ({type(e).__name__}: {e})") from None
    try:
        tokenizer = AutoTokenizer.from_pretrained(str(d), local_files_only=True)
    except Exception as e:
        raise CriticLoadError(f"{d}: critic tokenizer files are missing or corrupt ({type(e).__name__}: {e})") from None
    return tokenizer, model


def _check_safetensors(path: Path) -> None:
    """A safetensors file is an 8-byte header size, a JSON header, then the tensor bytes: check all three add up,
    so a truncated or overwritten file is reported by name (instead of failing somewhere inside torch)."""
    try:
        with path.open("rb") as f:
            n = int.from_bytes(f.read(8), "little")
            if not 2 <= n <= 100_000_000:
                raise ValueError(f"header size {n} is implausible")
            header = json.loads(f.read(n))
        end = max((v["data_offsets"][1] for k, v in header.items() if k != "__metadata__"), default=0)
        size = path.stat().st_size
        if size != 8 + n + end:
            raise ValueError(f"file is {size} bytes, its header describes {8 + n + end}")
    except Exception as e:
        raise CriticLoadError(
            f"{path}: critic weights file is corrupt or truncated ({type(e).__name__}: {e})"
        ) from None


class _Critic:
    """Shared machinery: texts -> one number each, in batches, uncached texts only."""

    def __init__(
        self,
        path: str | Path,
        *,
        batch_size: int,  # no defaults: load_critic_from_params (params' critics.scoring) or load_critic's own
        cache_size: int,
        quantize: bool,
        num_threads: int | None = None,  # None: torch's own thread count
    ):
        import torch

        if num_threads is not None:
            torch.set_num_threads(num_threads)
        self.path = Path(path)
        self.meta = read_meta(self.path)
        self.kind = self.meta["kind"]
        self.max_length = int(self.meta.get("max_length", 256))
        self.batch_size = max(1, int(batch_size))
        self.cache_size = max(0, int(cache_size))
        self.quantized = bool(quantize)
        self.tokenizer, model = _load_model(self.path, self.kind, self.max_length)
        self.pad_token_id = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else 0
        model.eval()
        if quantize:
            model = quantize_int8(model)
        self.model = model
        self._cache: OrderedDict[str, float] = OrderedDict()
        self.hits = self.misses = 0

    # -- raw model output -------------------------------------------------------------------
    def _forward(self, texts: list[str]) -> np.ndarray:
        import torch

        out = np.empty(len(texts), dtype=np.float64)
        packs = encode(
            self.tokenizer,
            texts,
            self.max_length,
            min(MAX_PACK_CANDIDATES, self.batch_size),
        )
        packs.sort(key=lambda p: len(p["input_ids"]))  # similar lengths per batch: little padding
        batches: list[list[dict]] = []
        n = 0
        for p in packs:
            if not batches or n + len(p["rows"]) > self.batch_size:
                batches.append([])
                n = 0
            batches[-1].append(p)
            n += len(p["rows"])
        with torch.inference_mode():
            for batch in batches:
                logits = self.model(**collate_packs(batch, self.pad_token_id))["logits"].reshape(-1).double().numpy()
                out[[i for p in batch for i in p["rows"]]] = self._transform(logits)
        return out

    def _transform(self, raw: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _values(self, texts) -> np.ndarray:
        if isinstance(texts, str):
            raise TypeError("pass a list of texts, not one string")
        texts = list(texts)
        for t in texts:
            if not isinstance(t, str):
                raise TypeError(f"critic inputs must be strings, got {type(t).__name__}")
        if self.cache_size == 0:
            self.misses += len(texts)
            return self._forward(texts)
        result = np.empty(len(texts), dtype=np.float64)
        todo: dict[str, list[int]] = {}
        for i, t in enumerate(texts):
            v = self._cache.get(t)
            if v is None:
                todo.setdefault(t, []).append(i)
            else:
                self._cache.move_to_end(t)
                result[i] = v
        self.hits += len(texts) - sum(len(v) for v in todo.values())
        self.misses += sum(len(v) for v in todo.values())
        if todo:
            new = list(todo)
            for t, v in zip(new, self._forward(new)):
                result[todo[t]] = v
                self._cache[t] = float(v)
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return result

    def clear_cache(self) -> None:
        self._cache.clear()
        self.hits = self.misses = 0

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, quantized={self.quantized})"


class FeasibilityScorer(_Critic):
    """C_F: P(feasible) per candidate text."""

    def _transform(self, raw):
        return 1.0 / (1.0 + np.exp(-raw))

    def p_feasible(self, texts: list[str]) -> np.ndarray:
        return self._values(texts)


class QualityScorer(_Critic):
    """C_Q or DGAP's critic: a score on the 0-10 label scale per candidate text."""

    def _transform(self, raw):
        return raw * float(self.meta.get("label_scale", 1.0)) + float(self.meta.get("label_center", 0.0))

    def score(self, texts: list[str]) -> np.ndarray:
        return self._values(texts)


SCORERS = {c.__name__: c for c in (FeasibilityScorer, QualityScorer)}  # a CriticSpec's `scorer`


def load_critic(
    path: str | Path,
    *,
    batch_size: int = LIBRARY_BATCH_SIZE,
    cache_size: int = LIBRARY_CACHE_SIZE,
    quantize: bool = False,
    num_threads: int | None = None,
) -> FeasibilityScorer | QualityScorer:
    """A trained critic directory -> its kind's scorer (pipeline.critics.base.CRITICS): FeasibilityScorer
    (kind 'feasibility') or QualityScorer ('quality', 'dgap'). Its defaults are the library's (fp32; see
    LIBRARY_BATCH_SIZE), not params.yaml's: the pipeline calls load_critic_from_params.

    Raises FileNotFoundError (missing directory, meta or weights), CriticLoadError (corrupt files) or
    pipeline.text.RenderingMismatch (trained on another text rendering), each naming the file."""
    kind = read_meta(path)["kind"]
    cls = SCORERS[kind_spec(kind).scorer]
    return cls(path, batch_size=batch_size, cache_size=cache_size, quantize=quantize, num_threads=num_threads)


def load_critic_from_params(path: str | Path, scoring) -> FeasibilityScorer | QualityScorer:
    """load_critic with a `pipeline.config.CriticScoringParams` (params.yaml's critics.scoring), every setting
    from it: the pipeline's way to load a critic."""
    return load_critic(
        path,
        batch_size=scoring.batch_size,
        cache_size=scoring.cache_size,
        quantize=scoring.quantize,
        num_threads=scoring.num_threads,
    )
