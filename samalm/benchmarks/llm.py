"""``samalm bench llm``: seconds and tokens per decision with the embedded model.

This reuses ``bench/llm_decision.py`` (the llm helper's benchmark: warm-up, decisions over
observations sharing the static prompt prefix, the same prompts with a unique nonce first so
nothing can be reused, and prefill-only timings) instead of repeating it, and reduces its
output to the figures of issue 9: seconds and tokens per decision, with and without prefix
caching. The embedded server (llama.cpp + SmolLM2-135M) is started on a free port unless
``--url`` names a running one.
"""

from __future__ import annotations

import asyncio
import importlib.util
from pathlib import Path
from types import ModuleType
from typing import Any

from samalm.benchmarks.stats import machine
from samalm.errors import ConfigError

__all__ = ["reduce", "run_llm"]


def _decision_module() -> ModuleType:
    path = Path(__file__).resolve().parents[2] / "bench" / "llm_decision.py"
    if not path.exists():
        raise ConfigError(f"bench llm: {path} not found (run from a source checkout)")
    spec = importlib.util.spec_from_file_location("samalm_bench_llm_decision", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def reduce(raw: dict[str, Any]) -> dict[str, Any]:
    """The issue-9 figures from ``bench/llm_decision.py``'s JSON (pure).

    >>> r = reduce({"decision_s": {"p50": 1.0}, "prompt_tokens": 300, "completion_tokens": 40,
    ...             "prefix_cache": {"decision_s_no_reuse": {"p50": 2.0}, "decision_speedup": 2.0,
    ...                              "prefill_s_shared_prefix": {"p50": 0.2},
    ...                              "prefill_s_no_reuse": {"p50": 0.9}, "prefill_speedup": 4.5}})
    >>> r["decision_s"], r["decision_s_no_cache"], r["cache_speedup"], r["tokens_per_decision"]
    (1.0, 2.0, 2.0, 340)
    """
    pc = raw.get("prefix_cache") or {}
    pt, ct = raw.get("prompt_tokens"), raw.get("completion_tokens")
    return {
        "bench": "llm", "model": raw.get("model"),
        "decision_s": (raw.get("decision_s") or {}).get("p50"),
        "decision_s_no_cache": (pc.get("decision_s_no_reuse") or {}).get("p50"),
        "cache_speedup": pc.get("decision_speedup"),
        "prefill_s": (pc.get("prefill_s_shared_prefix") or {}).get("p50"),
        "prefill_s_no_cache": (pc.get("prefill_s_no_reuse") or {}).get("p50"),
        "prefill_speedup": pc.get("prefill_speedup"),
        "prompt_tokens": pt, "completion_tokens": ct,
        "tokens_per_decision": (pt + ct) if pt is not None and ct is not None else None,
        "cold_first_decision_s": raw.get("cold_first_decision_s"),
        "decisions_ok": raw.get("decisions_ok"),
        "probe_copied": raw.get("probe_copied"),
        "threads": raw.get("threads"),
    }


def run_llm(*, url: str | None = None, calls: int = 6, grammar_last: bool = True
            ) -> dict[str, Any]:
    if calls < 2:
        raise ConfigError(f"--calls: must be >= 2, got {calls}")
    if url and not grammar_last:
        # The sampler is the server's: a running one cannot be switched from here.
        raise ConfigError("bench llm: --library-sampler starts its own server; "
                          "it cannot be given with --url")
    mod = _decision_module()
    if url:
        raw = asyncio.run(mod._run(url, calls))
    else:
        from samalm.llm.embedded import EmbeddedServer

        with EmbeddedServer(grammar_last=grammar_last) as srv:
            raw = asyncio.run(mod._run(srv.url, calls))
            raw["threads"] = srv.n_threads
    out = reduce(raw)
    # Which sampler the server ran ("the server at --url": this process cannot tell).
    out["sampler"] = None if url else ("grammar-last" if grammar_last else "library")
    out["raw"] = raw
    out["machine"] = machine()
    return out
