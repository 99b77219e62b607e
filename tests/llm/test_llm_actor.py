"""Actor, centralized actor and LLM critics against the fake server (TEST DOUBLE)."""

from __future__ import annotations

import math

import msgspec
import pytest

from samalm.config import CriticConfig
from samalm.core.critics import CriticParams, local_critic
from samalm.core.rounds import Feedback
from samalm.core.world_model import build_world_model, render_text
from samalm.deadline import Deadline
from samalm.llm.actor import LLMActor, result_trace
from samalm.llm.centralized import CentralizedActor
from samalm.llm.client import LLMClient
from samalm.llm.critic import LLMLocalCritic
from samalm.llm.embedded import free_port
from samalm.state import Velocity
from tests.helpers.llm_servers import fake_script, fake_stats
from tests.llm.conftest import llm_cfg, make_obs

PARAMS = CriticParams.from_config(CriticConfig())


def _text(obs, hints=True):
    return render_text(build_world_model(obs, None, hints=hints))


async def _propose(url, obs, *, hints=True, feedback=None, fallback="safe_heading", **cfg):
    async with LLMClient(llm_cfg(url, **cfg), name=f"robot-{obs.me.id}") as c:
        actor = LLMActor(c, few_shot=hints, fallback=fallback)
        return await actor.propose(obs, _text(obs, hints), feedback, Deadline.after(5))


async def test_actor_takes_goal_velocity_when_free(fresh_fake):
    obs = make_obs(gx=0.0, gy=4.0)
    r = await _propose(fresh_fake, obs)
    assert r.ok and r.fallback_used is None and r.error_kind is None
    assert r.action == Velocity(0.0, 1.25) and not r.clamped
    assert r.reasoning.startswith("fake:") and r.how == "json"
    assert r.prompt_tokens > 0 and r.latency_s > 0
    # system, two few-shot pairs, the query
    assert [m["role"] for m in r.messages] == ["system", "user", "assistant", "user",
                                               "assistant", "user"]


async def test_actor_takes_safer_velocity_when_a_human_is_close(fresh_fake):
    obs = make_obs(px=-1.0, py=0.5, gx=4.0, gy=0.5, vx=0.9, humans=[(-0.1, 0.6, -0.6, 0.0)],
                   rtype="dog", v_pref=1.0, rho_pref=0.3)
    wm = build_world_model(obs, None, hints=True)
    sx, sy = wm.hints.safer_velocity
    r = await _propose(fresh_fake, obs)
    assert r.action.vx == pytest.approx(round(sx, 2)) and r.action.vy == pytest.approx(
        round(sy, 2))


async def test_actor_faithful_goes_to_goal_from_positions(fresh_fake):
    obs = make_obs(px=0.0, py=0.0, gx=3.0, gy=4.0)  # no hints, no few-shot
    r = await _propose(fresh_fake, obs, hints=False)
    assert len(r.messages) == 2
    assert "goal velocity" not in r.messages[-1]["content"]
    assert r.action.vx == pytest.approx(0.75) and r.action.vy == pytest.approx(1.0)


async def test_feedback_is_in_the_prompt_and_followed(fresh_fake):
    obs = make_obs()
    fb = Feedback(local_reason="action brings robot-0 within 0.80 m of human-1 at t+1; "
                               "try [0.40, -0.30]", global_reason="ok")
    r = await _propose(fresh_fake, obs, feedback=fb)
    last = r.messages[-1]["content"]
    assert "Local critic: action brings" in last and "Team critic: ok" in last
    assert last.index("Observation:") < last.index("Local critic") < last.index("step by step")
    assert r.action == Velocity(0.4, -0.3)


async def test_huge_answer_is_clamped_to_v_pref(fresh_fake):
    fake_script(fresh_fake, ["huge"])
    r = await _propose(fresh_fake, make_obs(v_pref=1.25))
    assert r.ok and r.clamped and r.raw_action == Velocity(1e6, -1e6)
    assert math.hypot(r.action.vx, r.action.vy) == pytest.approx(1.25)
    assert r.action.vx == pytest.approx(1.25 / math.sqrt(2))


@pytest.mark.parametrize(("fault", "kind"), [("garbage", "parse"), ("nan", "parse"),
                                             ("http500", "http"), ("drop", "dropped")])
async def test_failures_give_the_fallback_and_say_so(fresh_fake, fault, kind):
    fake_script(fresh_fake, [fault])
    obs = make_obs(vx=0.2, vy=0.1)
    r = await _propose(fresh_fake, obs, fallback="hold")
    assert not r.ok and r.fallback_used == "hold" and r.error_kind == kind
    assert r.action == Velocity(0.2, 0.1) and r.error


async def test_timeout_gives_safe_heading():
    from tests.helpers.llm_servers import fake_llm_server

    with fake_llm_server(fault="slow") as url:
        async with LLMClient(llm_cfg(url), name="r0") as c:
            actor = LLMActor(c, few_shot=True, fallback="safe_heading")
            obs = make_obs()
            r = await actor.propose(obs, _text(obs), None, Deadline.after(0.3))
    assert r.error_kind == "timeout" and r.action == Velocity(0.0, 1.25)


async def test_refused_connection_gives_stop():
    url = f"http://127.0.0.1:{free_port()}"
    r = await _propose(url, make_obs(vx=1.0), fallback="stop")
    assert r.error_kind == "connect" and r.action == Velocity(0.0, 0.0)


async def test_result_trace_drops_static_turns(fresh_fake):
    r = await _propose(fresh_fake, make_obs())
    t = result_trace(r)
    assert len(t["messages"]) == 1 and t["messages"][0]["role"] == "user"
    assert t["prompt_version"].startswith("samalm-prompts/")
    assert len(result_trace(r, static_prompt=True)["messages"]) == 6
    msgspec.json.encode(t)  # JSON-able for the episode record


# --- centralized ------------------------------------------------------------------------------


async def test_centralized_answers_every_robot(fresh_fake):
    o0 = make_obs(rid=0, gx=0.0, gy=4.0)
    o1 = make_obs(rid=1, px=2.0, py=0.0, gx=2.0, gy=-4.0, rtype="dog", v_pref=1.0,
                  rho_pref=0.3)
    obs = {0: o0, 1: o1}
    texts = {i: _text(o) for i, o in obs.items()}
    async with LLMClient(llm_cfg(fresh_fake), name="central") as c:
        res = await CentralizedActor(c, few_shot=True).propose_all(obs, texts, Deadline.after(5))
        calls = c.stats.calls
    assert calls == 1
    assert res[0].action == Velocity(0.0, 1.25) and res[1].action == Velocity(0.0, -1.0)
    assert res[0].ok and res[1].ok
    total = fake_stats(fresh_fake)["last_request"]
    assert "Robot 0 —" in total["messages"][-1]["content"]
    assert res[0].prompt_tokens + res[1].prompt_tokens > 0


async def test_centralized_missing_robot_and_failure(fresh_fake):
    obs = {0: make_obs(rid=0), 5: make_obs(rid=5, gx=4.0, gy=0.0)}
    texts = {0: _text(obs[0]), 5: "garbled text without a robot block"}
    async with LLMClient(llm_cfg(fresh_fake), name="central") as c:
        actor = CentralizedActor(c, few_shot=False, fallback="stop")
        res = await actor.propose_all(obs, texts, Deadline.after(5))
        # both "Robot <id> —" blocks are in the prompt; robot 5's text gives the fake nothing
        assert res[0].action == Velocity(0.0, 1.25) and res[5].action == Velocity(0.0, 0.0)
        fake_script(fresh_fake, ["http500"])
        res = await actor.propose_all(obs, texts, Deadline.after(5))
    assert all(r.error_kind == "http" and r.action == Velocity(0.0, 0.0) for r in res.values())


async def test_centralized_missing_id_gets_fallback(fresh_fake):
    from samalm.llm.answers import CentralAnswer, RobotCommand
    from samalm.llm.client import Completion

    class OneRobotClient:
        cfg = llm_cfg(fresh_fake)

        async def complete(self, messages, answer_type, deadline, *, max_tokens=None):
            assert answer_type is CentralAnswer and max_tokens >= 40 + 24 * 2
            return Completion(CentralAnswer([RobotCommand(0, 0.1, 0.2)]), "{}", 9, 3, 0.5)

    obs = {0: make_obs(rid=0), 1: make_obs(rid=1)}
    res = await CentralizedActor(OneRobotClient(), fallback="stop").propose_all(
        obs, {0: "", 1: ""}, Deadline.after(5))
    assert res[0].action == Velocity(0.1, 0.2) and res[0].prompt_tokens == 5
    assert res[1].error_kind == "missing" and res[1].prompt_tokens == 4


# --- LLM critics ------------------------------------------------------------------------------


def _close_obs():
    # dis_s = 0.45 + 0.3 + 0.3 = 1.05, dis_c + 0.1 = 0.7: a still human 0.6 m ahead
    return make_obs(humans=[(0.0, 0.6, 0.0, 0.0)])


async def test_llm_critic_scores_the_checklist(fresh_fake):
    obs = _close_obs()
    action = Velocity(0.0, 0.0)
    async with LLMClient(llm_cfg(fresh_fake), name="critic") as c:
        critic = LLMLocalCritic(c, PARAMS, mode="llm", suggest=False)
        res = await critic.score(obs, action, Deadline.after(5))
    rule = local_critic(obs, action, PARAMS, suggest=False)
    # social now + t+1 (5 + 5), collision now + t+1 (10 + 10) = 30
    assert res.score == 70.0 == rule.score
    assert critic.stats.llm_used == 1 and critic.last_trace["source"] == "llm"


@pytest.mark.parametrize("fault", ["huge", "nan", "http500"])
async def test_llm_critic_invalid_score_or_failure_falls_back_to_rule(fresh_fake, fault):
    obs = _close_obs()
    fake_script(fresh_fake, [fault])
    async with LLMClient(llm_cfg(fresh_fake), name="critic") as c:
        critic = LLMLocalCritic(c, PARAMS, mode="llm", suggest=True)
        res = await critic.score(obs, Velocity(0.0, 1.0), Deadline.after(5))
    rule = local_critic(obs, Velocity(0.0, 1.0), PARAMS, suggest=True)
    assert res.score == rule.score and res.reason == rule.reason
    assert critic.stats.rule_fallbacks == 1
    assert (critic.stats.invalid_scores == 1) == (fault == "huge")  # 1e6 > 100


async def test_hybrid_keeps_rule_score_with_llm_reason(fresh_fake):
    obs = _close_obs()
    async with LLMClient(llm_cfg(fresh_fake), name="critic") as c:
        critic = LLMLocalCritic(c, PARAMS, mode="hybrid", suggest=True)
        res = await critic.score(obs, Velocity(0.0, 1.0), Deadline.after(5))
    rule = local_critic(obs, Velocity(0.0, 1.0), PARAMS, suggest=True)
    assert res.score == rule.score and res.penalties == rule.penalties
    assert res.reason.startswith(f"fake reason for score {rule.score:.1f}")
    s = rule.suggested
    assert s is not None and res.reason.endswith(f"try [{s.vx:.2f}, {s.vy:.2f}]")


def test_critic_mode_validated():
    with pytest.raises(ValueError):
        LLMLocalCritic(None, PARAMS, mode="rule")
