"""Grammar-last greedy sampling (samalm.llm.grammar_last): the library's token, found sooner.

The pure choice is checked against the definition (the first maximum among the tokens the
grammar allows) on random logits; the patch is checked on the REAL embedded model in process,
answer for answer against llama-cpp-python's own sampler.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from samalm.llm import grammar_last
from samalm.llm.embedded import server_command


def _definition(logits: np.ndarray, allowed: np.ndarray) -> int:
    masked = np.where(allowed, logits, -np.inf)
    return int(np.argmax(masked))  # llama.cpp's greedy: the first maximum


@pytest.mark.parametrize("seed", range(40))
def test_pick_token_is_the_first_maximum_among_allowed_tokens(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    # Few distinct values, so that ties are common; some cases allow almost nothing.
    logits = rng.integers(-3, 4, size=n).astype(np.float32)
    allowed = rng.random(n) < rng.choice([0.02, 0.3, 0.9, 1.0])
    expected = _definition(logits, allowed)
    asked: list[int] = []

    def allows(t: int) -> bool:
        asked.append(t)
        return bool(allowed[t])

    def mask() -> None:
        logits[~allowed] = -np.inf

    top = int(np.argmax(logits))
    token, whole = grammar_last.pick_token(logits, allows, mask)
    assert token == expected
    assert asked == [top]  # the grammar is asked about one token, once
    assert whole == (not allowed[top])


def test_the_server_command_runs_grammar_last_unless_told_otherwise(tmp_path):
    common = dict(host="127.0.0.1", port=8080, n_threads=2, cache=False)
    assert server_command(tmp_path / "m.gguf", **common)[1:3] == ["-m", "samalm.llm.llama_serve"]
    plain = server_command(tmp_path / "m.gguf", grammar_last=False, **common)
    assert plain[1:3] == ["-m", "llama_cpp.server"]
    assert plain[3:] == server_command(tmp_path / "m.gguf", **common)[3:]


@pytest.mark.embedded
@pytest.mark.timeout(600)
def test_grammar_last_answers_are_the_librarys_token_for_token():
    llama_cpp = pytest.importorskip("llama_cpp")
    from llama_cpp.llama_grammar import LlamaGrammar

    from samalm.llm.answers import ActorAnswer, answer_schema
    from samalm.llm.embedded import find_gguf

    library_sample = llama_cpp.Llama.sample
    assert grammar_last.install() and grammar_last.install()  # idempotent
    patched = llama_cpp.Llama.sample
    assert patched is not library_sample
    llm = llama_cpp.Llama(model_path=str(find_gguf()), n_ctx=1024, n_threads=2, seed=0,
                          verbose=False)
    schema = json.dumps(answer_schema(ActorAnswer))
    try:
        answers = {}
        for goal in ("(4.0, 0.0)", "(-2.5, 3.0)"):
            messages = [
                {"role": "system", "content": "You steer a robot. Answer with its velocity "
                 "as JSON: vx, vy in m/s and a short reasoning."},
                {"role": "user", "content": f"I am at (0, 0), my goal is at {goal}, a human "
                 "is at (1.0, 0.5) walking toward me. My speed is at most 1.0 m/s."}]
            for name, sample in (("library", library_sample), ("grammar_last", patched)):
                llama_cpp.Llama.sample = sample
                before = grammar_last.counts.one_token + grammar_last.counts.whole_vocabulary
                r = llm.create_chat_completion(
                    messages=messages, temperature=0.0, max_tokens=48, seed=0,
                    grammar=LlamaGrammar.from_json_schema(schema, verbose=False))
                after = grammar_last.counts.one_token + grammar_last.counts.whole_vocabulary
                answers[goal, name] = r["choices"][0]["message"]["content"]
                used, n = after - before, r["usage"]["completion_tokens"]
                # Every token through grammar-last, and the end-of-answer token too (sampled,
                # not counted as a completion token).
                assert (n <= used <= n + 1) if name == "grammar_last" else used == 0, (name, used)
            assert answers[goal, "grammar_last"] == answers[goal, "library"]
            assert answers[goal, "grammar_last"].lstrip().startswith('{"vx"')
        # A temperature above 0 is not greedy: the library's own sampler chooses.
        llama_cpp.Llama.sample = patched
        library_before = grammar_last.counts.library
        llm.create_chat_completion(messages=messages, temperature=0.7, max_tokens=4, seed=0,
                                   grammar=LlamaGrammar.from_json_schema(schema, verbose=False))
        assert grammar_last.counts.library >= library_before + 4
    finally:
        llama_cpp.Llama.sample = patched
        llm.close()
