"""Where the client sends its calls for a base URL with a path of its own, over real HTTP
against the fake LLM server (TEST DOUBLE) serving its API under ``--base-path``.

Gemini's OpenAI endpoint is ``https://generativelanguage.googleapis.com/v1beta/openai/``; the
client used to put ``/v1`` after any base URL that did not end in it, so every call there went
to ``.../v1beta/openai/v1/chat/completions``, a 404.
"""

from __future__ import annotations

from samalm.deadline import Deadline
from samalm.errors import LLMHTTPError
from samalm.llm.answers import ActorAnswer
from samalm.llm.client import LLMClient
from tests.helpers.llm_servers import fake_llm_server, fake_stats
from tests.llm.conftest import llm_cfg, samalm_up_on

MSGS = [{"role": "user", "content": "Answer with a velocity."}]
GEMINI_PATH = "/v1beta/openai"


async def test_a_base_url_with_its_own_path_is_used_as_given():
    with fake_llm_server(base_path=GEMINI_PATH) as url:
        async with LLMClient(llm_cfg(url + GEMINI_PATH + "/", retries=0), name="r0") as client:
            assert client.url == url + GEMINI_PATH + "/chat/completions"
            done = await client.complete(MSGS, ActorAnswer, Deadline.after(5))
            models = await client.list_models(Deadline.after(5))
        # the fake serves nothing under /v1 here, so the path is what was asked for
        async with LLMClient(llm_cfg(url, retries=0), name="r1") as plain:
            try:
                await plain.complete(MSGS, ActorAnswer, Deadline.after(5))
            except LLMHTTPError as exc:
                status = exc.status
        sent = fake_stats(url)
    assert done.value is not None and done.attempts == 1
    assert models == ["samalm-fake"]
    assert status == 404 and sent["chat_requests"] == 1


def test_samalm_up_on_a_gemini_style_base_url(tmp_path):
    with fake_llm_server(base_path=GEMINI_PATH) as url:
        proc, summary = samalm_up_on(url + GEMINI_PATH, tmp_path / "up")
        sent = fake_stats(url)
    assert summary["llm_calls"] > 0 and summary["llm_failures"] == {}
    assert sent["chat_requests"] == summary["llm_calls"]
    # the endpoint check found the model list where the calls go
    assert "model list" not in proc.stderr and "not listed" not in proc.stderr, proc.stderr
