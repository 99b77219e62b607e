"""Greedy sampling under a grammar, with the grammar asked last: the embedded server's sampler.

llama-cpp-python (0.3.36) samples each token through one llama.cpp sampler chain: the repeat
penalties, then the grammar of the answer's JSON schema, then greedy. The grammar sampler
checks every token of the vocabulary (49 152 for SmolLM2) against the grammar at every step:
a quarter of each generated token's time on a 2-vCPU VM (README, "The embedded model").

At temperature 0 the chain picks the first most likely token among those the grammar allows.
When the first most likely token of all is allowed, it is that token (:func:`pick_token`), so
the grammar need only be asked about that one token, and sees the whole vocabulary only when it
refuses it. The token chosen is always the library's; llama.cpp's own sampler
(``common/sampling.cpp``) does the same. Anything else (a temperature above 0, a logits
processor, a chain of another shape) goes to the library's sampler unchanged.

:func:`install` patches ``llama_cpp.Llama.sample`` in this process; ``samalm.llm.llama_serve``
calls it before it starts llama-cpp-python's server.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np

__all__ = ["SamplerCounts", "counts", "install", "pick_token"]


class SamplerCounts(msgspec.Struct):
    """Tokens sampled in this process, by the way they were chosen."""

    one_token: int = 0  # the grammar allowed the most likely token
    whole_vocabulary: int = 0  # it refused it, and then saw every token
    library: int = 0  # not a greedy grammar chain: the library's own sampler


counts = SamplerCounts()


def pick_token(logits: np.ndarray, allows: Callable[[int], bool],
               mask: Callable[[], None]) -> tuple[int, bool]:
    """The greedy token under a grammar: the first maximum of ``logits`` among allowed tokens.

    ``allows(t)`` asks the grammar about token ``t`` alone; ``mask()`` sets the logit of every
    token the grammar refuses to -inf in place, as llama.cpp's grammar sampler does. Returns
    the token and whether the whole vocabulary had to be masked. If the first maximum of all
    is allowed, no allowed token has a larger logit and any with an equal one comes after it,
    so it is also the first maximum among the allowed ones.

    >>> logits = np.array([1.0, 3.0, 3.0, 2.0], dtype=np.float32)
    >>> pick_token(logits, lambda t: True, lambda: None)
    (1, False)
    >>> def refuse_1():
    ...     logits[1] = -np.inf
    >>> pick_token(logits, lambda t: t != 1, refuse_1)
    (2, True)
    """
    t = int(np.argmax(logits))
    if allows(t):
        return t, False
    mask()
    return int(np.argmax(logits)), True


def install() -> bool:
    """Patch ``llama_cpp.Llama.sample`` with grammar-last greedy sampling (idempotent).

    Returns False, and patches nothing, where llama-cpp-python is missing or lacks the
    sampler API this needs.
    """
    try:
        from llama_cpp import llama_cpp as lib
        from llama_cpp.llama import Llama
    except ImportError:
        return False
    needed = ("llama_sampler_chain_n", "llama_sampler_chain_get", "llama_sampler_name",
              "llama_sampler_apply", "llama_sampler_accept", "llama_get_logits_ith",
              "llama_token_data", "llama_token_data_array", "llama_token_data_p")
    if any(not hasattr(lib, name) for name in needed):
        return False
    if ctypes.sizeof(lib.llama_token_data) != _TOKEN_DATA.itemsize:
        return False
    if getattr(Llama.sample, "_samalm_grammar_last", False):
        return True
    Llama.sample = _patched(Llama.sample, lib)
    return True


# ---------------------------------------------------------------------------------------------
# The ctypes edge: llama.cpp's sampler chain and logits, as llama_sampler_sample uses them.

# llama_token_data {int32 id; float logit; float p}
_TOKEN_DATA = np.dtype([("id", np.intc), ("logit", np.single), ("p", np.single)], align=True)
_CHAIN = (b"penalties", b"grammar", b"greedy")  # _init_sampler's chain at temp 0 with a grammar


def _patched(library_sample: Callable[..., int], lib: Any) -> Callable[..., int]:
    @functools.wraps(library_sample)
    def sample(self: Any, *args: Any, **kwargs: Any) -> int:
        chain = getattr(self, "_sampler", None)
        if (args or kwargs.get("temp", 0.8) != 0.0 or kwargs.get("grammar") is None
                or kwargs.get("logits_processor") is not None or chain is None
                or not _is_greedy_grammar_chain(lib, chain.sampler)):
            counts.library += 1
            return library_sample(self, *args, **kwargs)
        idx = kwargs.get("idx")
        ridx = idx - self.n_tokens if idx is not None else -1
        logits_p = lib.llama_get_logits_ith(self._ctx.ctx, ridx)
        if not logits_p:
            counts.library += 1
            return library_sample(self, *args, **kwargs)
        return _sample(lib, self, chain.sampler, logits_p)

    sample._samalm_grammar_last = True  # type: ignore[attr-defined]
    return sample


def _is_greedy_grammar_chain(lib: Any, chain: Any) -> bool:
    if lib.llama_sampler_chain_n(chain) != len(_CHAIN):
        return False
    # llama.cpp names a sampler "?penalties" when its settings make it a no-op (a repeat
    # penalty of 1): the chain still applies it, and so does _sample.
    return all(lib.llama_sampler_name(lib.llama_sampler_chain_get(chain, i)).lstrip(b"?") == name
               for i, name in enumerate(_CHAIN))


def _sample(lib: Any, llama: Any, chain: Any, logits_p: Any) -> int:
    n_vocab = llama._n_vocab
    cand = getattr(llama, "_samalm_candidates", None)
    if cand is None or len(cand) != n_vocab:
        # One buffer per model, as llama_sampler_sample's vector: {id, logit, 0} per token.
        cand = np.zeros(n_vocab, dtype=_TOKEN_DATA)
        cand["id"] = np.arange(n_vocab, dtype=np.intc)
        llama._samalm_candidates = cand
        llama._samalm_one = np.zeros(1, dtype=_TOKEN_DATA)
    one = llama._samalm_one
    # Only the logits need refilling: ids never change, and no sampler of this chain writes p.
    cand["logit"] = np.ctypeslib.as_array(logits_p, shape=(n_vocab,))
    every = lib.llama_token_data_array(
        data=cand.ctypes.data_as(lib.llama_token_data_p), size=n_vocab, selected=-1,
        sorted=False)
    single = lib.llama_token_data_array(
        data=one.ctypes.data_as(lib.llama_token_data_p), size=1, selected=-1, sorted=False)
    penalties = lib.llama_sampler_chain_get(chain, 0)
    grammar = lib.llama_sampler_chain_get(chain, 1)
    lib.llama_sampler_apply(penalties, ctypes.byref(every))
    logits = cand["logit"]

    def allows(t: int) -> bool:
        one[0] = (t, logits[t], 0.0)
        lib.llama_sampler_apply(grammar, ctypes.byref(single))
        return bool(one[0]["logit"] != -np.inf)

    def mask() -> None:
        lib.llama_sampler_apply(grammar, ctypes.byref(every))

    token, whole = pick_token(logits, allows, mask)
    if whole:
        counts.whole_vocabulary += 1
    else:
        counts.one_token += 1
    # As llama_sampler_sample ends: every sampler of the chain takes the token (the penalties
    # remember it, the grammar advances past it).
    lib.llama_sampler_accept(chain, token)
    return token
