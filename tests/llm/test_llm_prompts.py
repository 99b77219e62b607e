"""Prompt layout: static parts first, E_i, T_i, D_i, Auto-CoT last; few-shot as chat turns."""

from __future__ import annotations

from samalm.core.rounds import Feedback
from samalm.core.world_model import TASK_DESCRIPTION, TASK_DESCRIPTION_HINTS
from samalm.llm import prompts as P
from tests.llm.conftest import make_obs


def test_actor_prompt_order_and_static_prefix():
    obs = make_obs(rid=2, rtype="drone", v_pref=1.5, rho_pref=0.85)
    fb = Feedback(local_reason="too close; try [0.10, 0.20]", global_reason="pair too close")
    msgs = P.actor_messages(obs, "T_I_TEXT", fb, few_shot=True, hints=True)
    assert msgs[0]["role"] == "system" and msgs[0]["content"].startswith(TASK_DESCRIPTION_HINTS)
    last = msgs[-1]["content"]
    order = [last.index(x) for x in ("You are robot 2, a drone: preferred speed 1.50 m/s",
                                     "social distance 0.85 m", "T_I_TEXT", "Local critic: too",
                                     "Team critic: pair", "step by step")]
    assert order == sorted(order)
    # every robot's prompt shares the same system + few-shot prefix (the cacheable part)
    other = P.actor_messages(make_obs(rid=0), "OTHER", None, few_shot=True, hints=True)
    assert msgs[:-1] == other[:-1] and msgs[-1] != other[-1]


def test_few_shot_examples_copy_the_hint_values():
    (u1, a1), (u2, a2) = P.ACTOR_EXAMPLES
    assert "goal velocity [0.00, 1.25]" in u1 and "\nsafer velocity" not in u1
    assert a1.startswith('{"vx": 0.0, "vy": 1.25,')
    line = next(x for x in u2.splitlines() if x.startswith("safer velocity"))
    vx, vy = line.split("[")[1].split("]")[0].split(", ")
    assert a2.startswith(f'{{"vx": {float(vx)}, "vy": {float(vy)},')


def test_faithful_prompt_has_no_examples_and_no_hint_legend():
    msgs = P.actor_messages(make_obs(), "T", None, few_shot=False, hints=False)
    assert len(msgs) == 2
    assert msgs[0]["content"].startswith(TASK_DESCRIPTION)
    assert "safer velocity" not in msgs[0]["content"] + msgs[1]["content"]


def test_critic_prompt_holds_checklist_and_exact_distances():
    obs = make_obs(humans=[(0.0, 0.6, 0.0, 0.0)])
    msgs = P.critic_messages(obs, (0.0, 1.0), k=4, n_th=3)
    assert "5 for every human closer than the social distance" in msgs[0]["content"]
    # now 0.60; after one 0.25 s step at 1 m/s: 0.35; at t+k (1 s): |0.6 - 1.0| = 0.40
    assert ("human 0: distance now 0.60 m, at t+1 0.35 m, at t+k 0.40 m; dis_s 1.05 m, "
            "dis_c + 0.1 = 0.70 m") in msgs[1]["content"]
    assert "humans inside dis_s at t+k: 1" in msgs[1]["content"]


def test_central_prompt_has_every_robot():
    obs = {0: make_obs(rid=0), 3: make_obs(rid=3, rtype="dog", v_pref=1.0, rho_pref=0.3)}
    msgs = P.central_messages(obs, {0: "TEXT0", 3: "TEXT3"}, few_shot=True)
    last = msgs[-1]["content"]
    assert last.index("Robot 0 —") < last.index("TEXT0") < last.index("Robot 3 —")
    assert "Answer for robots 0, 3." in last and len(msgs) == 4
    assert '"actions"' in msgs[2]["content"]


def test_prompt_version_is_recorded():
    assert P.PROMPT_VERSION.startswith("samalm-prompts/")


def test_candidates_are_last_in_answer_syntax_preferred_first():
    from samalm.core.world_model import build_world_model, render_text
    from samalm.state import Velocity

    obs = make_obs(px=-1.0, py=0.5, gx=4.0, gy=0.5, vx=0.9, humans=[(-0.1, 0.6, -0.6, 0.0)],
                   rtype="dog", v_pref=1.0, rho_pref=0.3)
    wm = build_world_model(obs, None, hints=True)
    text = render_text(wm)
    sx, sy = wm.hints.safer_velocity
    fb = Feedback(local_reason="r", global_reason="g", suggestion=Velocity(0.5, -0.25))
    last = P.actor_messages(obs, text, fb, few_shot=True, hints=True)[-1]["content"]
    tail = last.splitlines()[-3:]
    assert tail == [
        """critics' suggested velocity: {"vx": 0.5, "vy": -0.25}""",
        f"""safer velocity: {{"vx": {round(sx, 2) + 0.0}, "vy": {round(sy, 2) + 0.0}}}""",
        """goal velocity: {"vx": 1.0, "vy": 0.0}""",
    ]
    # faithful: no candidates at all
    plain = P.actor_messages(obs, text, None, few_shot=False, hints=False)[-1]["content"]
    assert plain.rstrip().endswith("answer with the JSON object.")
    assert P.candidates_text("no hints here") == ""
