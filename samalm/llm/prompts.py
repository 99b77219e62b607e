"""Every prompt text SAMALM sends, in one versioned module.

Order inside a prompt (static first, so a server's prefix cache reuses it across robots, steps
and rounds):

1. system: the shared task description T̄ (``samalm.core.world_model.TASK_DESCRIPTION``) and
   the answer format;
2. few-shot examples as earlier user/assistant turns (enhanced profile; identical for every
   robot, so they are part of the cached prefix);
3. the final user turn: personality E_i, world-model text T_i, the critics' feedback D_i on a
   re-query, and the Auto-CoT instruction.

Few-shot examples exist because SmolLM2-135M, given only an observation, answers (0, 0) or
random numbers; with two examples it copies the suggested or the safer velocity (DESIGN.md).
One example copies the heading velocity, the other, where a human is too close, the safer one.

Any change of wording must bump :data:`PROMPT_VERSION`; the version is recorded with every call.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

from samalm.core.world_model import (
    TASK_DESCRIPTION,
    build_world_model,
    render_text,
    task_description,
)
from samalm.state import HumanObs, Observation, SelfState

__all__ = [
    "PROMPT_VERSION",
    "TASK_DESCRIPTION",
    "actor_messages",
    "auto_cot",
    "candidates_text",
    "central_messages",
    "critic_messages",
    "hybrid_reason_messages",
    "personality_text",
]

PROMPT_VERSION = "samalm-prompts/2"

Message = dict[str, str]

_TYPE_NAMES = {"mobile": "mobile robot", "dog": "robot dog", "drone": "drone"}

ACTOR_FORMAT = (
    "Answer with one JSON object and nothing else: "
    '{"vx": <number>, "vy": <number>, "reasoning": "<one short sentence>"}. '
    "vx and vy come first; reasoning is at most 120 characters."
)

AUTO_COT = (
    "Let's think step by step, briefly: where is the goal, which human is nearest, is a "
    "safer velocity given? Then answer with the JSON object."
)
AUTO_COT_FAITHFUL = (
    "Let's think step by step, briefly: where is the goal, which human is nearest and is it "
    "coming closer? Then answer with the JSON object."
)


def auto_cot(hints: bool) -> str:
    """The Auto-CoT instruction, last in the prompt; the faithful one names no hint."""
    return AUTO_COT if hints else AUTO_COT_FAITHFUL

# --- few-shot examples (static; the same for every robot) ---------------------------------------
#
# The example observations are rendered by the core's own world model, so the examples always
# have exactly the format of the real T_i, and their answers are the hint values it computed.


def _example_obs(rid: int, rtype: str, v_pref: float, rho_pref: float, p: tuple[float, float],
                 v: tuple[float, float], g: tuple[float, float],
                 human: tuple[float, float, float, float]) -> Observation:
    me = SelfState(id=rid, type=rtype, px=p[0], py=p[1], vx=v[0], vy=v[1], gx=g[0], gy=g[1],
                   radius=0.3, v_pref=v_pref, rho_pref=rho_pref,
                   heading=math.atan2(g[1] - p[1], g[0] - p[0]))
    h = HumanObs(id=2, px=human[0], py=human[1], vx=human[2], vy=human[3], radius=0.3)
    return Observation(step=4, time=1.0, dt=0.25, me=me, humans=(h,))


def _example(obs: Observation, why: str) -> tuple[str, str]:
    wm = build_world_model(obs, None, hints=True)
    assert wm.hints is not None
    vel = wm.hints.safer_velocity or wm.hints.goal_velocity
    text = render_text(wm)
    user = "\n".join([personality_text(obs), "Observation:", text, "", AUTO_COT,
                      candidates_text(text, None)])
    answer = (f'{{"vx": {round(vel[0], 2) + 0.0}, "vy": {round(vel[1], 2) + 0.0}, '
              f'"reasoning": "{why}"}}')
    return user, answer


def _examples() -> tuple[tuple[str, str], ...]:
    free = _example_obs(0, "mobile", 1.25, 0.45, (0.0, -3.0), (0.0, 1.2), (0.0, 4.0),
                        (2.5, 1.0, -0.3, 0.0))
    close = _example_obs(1, "dog", 1.0, 0.3, (-1.0, 0.5), (0.9, 0.0), (4.0, 0.5),
                         (-0.1, 0.6, -0.6, 0.0))
    return (
        _example(free, "No human is close, so I take the goal velocity."),
        _example(close, "human-2 is too close ahead, so I take the safer velocity."),
    )


def personality_text(obs: Observation) -> str:
    """E_i: the robot's type, preferred speed and social distance (paper §V-A)."""
    me = obs.me
    kind = _TYPE_NAMES.get(me.type, me.type)
    return (
        f"You are robot {me.id}, a {kind}: preferred speed {me.v_pref:.2f} m/s (never faster), "
        f"social distance {me.rho_pref:.2f} m."
    )


def feedback_text(local_reason: str, global_reason: str, suggestion: Any = None) -> str:
    """D_i = [R_i, R̄]: why the critics rejected the previous proposal.

    ``suggestion`` (enhanced profile) is the critics' nearest passing velocity for this robot;
    it goes last, nearest to the answer, where a small model copies it most reliably.
    """
    parts = ["Your previous proposal was rejected by the critics."]
    if local_reason:
        parts.append(f"Local critic: {local_reason.strip()}")
    if global_reason:
        parts.append(f"Team critic: {global_reason.strip()}")
    if suggestion is not None:
        parts.append(
            f"Critics' suggested velocity for you: [{suggestion.vx:.2f}, {suggestion.vy:.2f}]")
    parts.append("Propose a better velocity.")
    return "\n".join(parts)


def actor_messages(
    obs: Observation,
    world_text: str,
    feedback: Any | None = None,
    *,
    few_shot: bool = True,
    hints: bool = True,
) -> list[Message]:
    """The chat of one actor query (Eq. 2). ``feedback`` has ``local_reason``/``global_reason``.

    ``hints`` selects T̄ with the hint legend (enhanced) or without it (faithful).
    """
    msgs: list[Message] = [
        {"role": "system", "content": task_description(hints) + "\n\n" + ACTOR_FORMAT}
    ]
    if few_shot:
        for user, answer in ACTOR_EXAMPLES:
            msgs.append({"role": "user", "content": user})
            msgs.append({"role": "assistant", "content": answer})
    parts = [personality_text(obs), "Observation:", world_text.strip()]
    if feedback is not None:
        parts.append("")
        parts.append(feedback_text(getattr(feedback, "local_reason", ""),
                                   getattr(feedback, "global_reason", ""),
                                   getattr(feedback, "suggestion", None)))
    parts.append("")
    parts.append(auto_cot(hints))
    if hints:
        cands = candidates_text(world_text, getattr(feedback, "suggestion", None))
        if cands:
            parts.append(cands)
    msgs.append({"role": "user", "content": "\n".join(parts)})
    return msgs


# Core's hint lines (samalm.core.world_model.render_text): "safer velocity [0.86, 0.51] (...)".
_HINT_LINE = re.compile(r"^(goal velocity|safer velocity) \[(-?\d+(?:\.\d+)?), "
                        r"(-?\d+(?:\.\d+)?)\]", re.MULTILINE)


def candidates_text(world_text: str, suggestion: Any = None) -> str:
    """Enhanced profile: the velocities worth taking, preferred first, in the answer's syntax.

    Written last in the prompt, right before the answer. A probe on SmolLM2-135M: with the
    hints only inside T_i (as ``[x, y]``) it copied the intended velocity in 0 of 4 cases; with
    these lines in the answer's own JSON syntax at the end, in 3 of 4. Order: the critics'
    suggestion (re-query), the safer velocity, the goal velocity.
    """
    found = {name: (float(x), float(y)) for name, x, y in _HINT_LINE.findall(world_text)}
    rows: list[tuple[str, tuple[float, float]]] = []
    if suggestion is not None:
        rows.append(("critics' suggested velocity", (suggestion.vx, suggestion.vy)))
    for name in ("safer velocity", "goal velocity"):
        if name in found:
            rows.append((name, found[name]))
    return "\n".join(f'{name}: {{"vx": {_num(v[0])}, "vy": {_num(v[1])}}}' for name, v in rows)


def _num(x: float) -> str:
    return repr(round(float(x), 2) + 0.0)


# --- LLM critic (Eq. 5 checklist E_c) -------------------------------------------------------------

CRITIC_SYSTEM = (
    "You are the local critic of one robot walking among humans. You grade the robot's proposed "
    "velocity with this checklist. Start from 100 and subtract, for the proposed velocity held "
    "for the next steps and humans moving at constant velocity:\n"
    "- 5 for every human closer than the social distance dis_s, now and at t+1 (each counts);\n"
    "- 10 for every human closer than the collision distance dis_c + 0.1;\n"
    "- 5 x (n - n_th) when n, the number of humans inside dis_s at t+k, exceeds n_th.\n"
    "The score is at most 100 and has no lower bound. "
    'Answer with one JSON object and nothing else: {"score": <number>, "reason": "<one short '
    'sentence naming the clauses that hold>"}.'
)

HYBRID_SYSTEM = (
    "You explain a robot critic's verdict to the robot in one short sentence (at most 120 "
    "characters), naming what to change. "
    'Answer with one JSON object and nothing else: {"reason": "<sentence>"}.'
)


def critic_facts(
    obs: Observation, action: tuple[float, float], *, k: int, n_th: int, margin: float = 0.1
) -> str:
    """The numbers the checklist needs, computed exactly (the LLM only applies the rules)."""
    me = obs.me
    ax, ay = action
    lines = [
        f"Robot {me.id} ({_TYPE_NAMES.get(me.type, me.type)}) at ({me.px:.2f}, {me.py:.2f}) "
        f"proposes velocity ({ax:.2f}, {ay:.2f}); time step {obs.dt:.2f} s, k = {k}, "
        f"n_th = {n_th}."
    ]
    if not obs.humans:
        lines.append("No human is in view.")
    n_k = 0
    for h in obs.humans:
        dis_s = me.rho_pref + me.radius + h.radius
        dis_c = me.radius + h.radius
        d_now = math.hypot(h.px - me.px, h.py - me.py)
        d1 = _dist_after(me.px, me.py, ax, ay, h.px, h.py, h.vx, h.vy, obs.dt)
        dk = _dist_after(me.px, me.py, ax, ay, h.px, h.py, h.vx, h.vy, obs.dt * k)
        n_k += dk < dis_s
        lines.append(
            f"human {h.id}: distance now {d_now:.2f} m, at t+1 {d1:.2f} m, at t+k {dk:.2f} m; "
            f"dis_s {dis_s:.2f} m, dis_c + 0.1 = {dis_c + margin:.2f} m"
        )
    lines.append(f"humans inside dis_s at t+k: {n_k}")
    return "\n".join(lines)


def critic_messages(
    obs: Observation, action: tuple[float, float], *, k: int, n_th: int
) -> list[Message]:
    return [
        {"role": "system", "content": CRITIC_SYSTEM},
        {"role": "user", "content": critic_facts(obs, action, k=k, n_th=n_th)
         + "\n\nApply the checklist and answer with the JSON object."},
    ]


def hybrid_reason_messages(
    obs: Observation, action: tuple[float, float], score: float, rule_reason: str
) -> list[Message]:
    me = obs.me
    return [
        {"role": "system", "content": HYBRID_SYSTEM},
        {"role": "user", "content": (
            f"Robot {me.id} proposed velocity ({action[0]:.2f}, {action[1]:.2f}). "
            f"The checklist score is {score:.1f} of 100. Findings: {rule_reason.strip() or 'none'}"
            "\nWrite the reason."
        )},
    ]


# --- centralized baseline -------------------------------------------------------------------------

CENTRAL_FORMAT = (
    "You control every robot of the team at once. Answer with one JSON object and nothing else: "
    '{"actions": [{"id": <robot id>, "vx": <number>, "vy": <number>}, ...], "reasoning": '
    '"<one short sentence>"}, with one entry per robot.'
)



def _central_example() -> tuple[str, str]:
    blocks = []
    actions = []
    for user, answer in ACTOR_EXAMPLES:
        head, _, _ = user.partition("\n\n" + AUTO_COT)
        rid = int(head.split("robot ", 1)[1].split(",", 1)[0])
        blocks.append(f"Robot {rid} — {head}")
        a = answer.split('"reasoning"')[0]
        actions.append(f'{{"id": {rid}, {a.strip()[1:].rstrip(", ")}}}')
    user = "\n\n".join(blocks) + "\n\nAnswer for robots 0, 1. " + AUTO_COT
    answer = ('{"actions": [' + ", ".join(actions) + '], "reasoning": "robot 0 is free and '
              'takes its goal velocity; robot 1 takes its safer velocity."}')
    return user, answer


def central_messages(
    observations: Mapping[int, Observation],
    texts: Mapping[int, str],
    *,
    few_shot: bool = True,
    hints: bool = True,
) -> list[Message]:
    """One prompt with every robot's E_i and T_i; the answer lists every robot's velocity."""
    msgs: list[Message] = [
        {"role": "system", "content": task_description(hints) + "\n\n" + CENTRAL_FORMAT}
    ]
    if few_shot:
        user, answer = CENTRAL_EXAMPLE
        msgs.append({"role": "user", "content": user})
        msgs.append({"role": "assistant", "content": answer})
    blocks = []
    for rid in sorted(observations):
        obs = observations[rid]
        blocks.append(
            f"Robot {rid} — {personality_text(obs)}\nObservation:\n{texts.get(rid, '').strip()}"
        )
    ids = ", ".join(str(r) for r in sorted(observations))
    msgs.append({"role": "user", "content": "\n\n".join(blocks)
                 + f"\n\nAnswer for robots {ids}. " + auto_cot(hints)})
    return msgs


# --- private helpers ---------------------------------------------------------------------------


def _dist_after(px: float, py: float, ax: float, ay: float, hx: float, hy: float,
                hvx: float, hvy: float, t: float) -> float:
    return math.hypot((hx + hvx * t) - (px + ax * t), (hy + hvy * t) - (py + ay * t))


# Built last: the examples use personality_text and the core's world model.
ACTOR_EXAMPLES: tuple[tuple[str, str], ...] = _examples()
CENTRAL_EXAMPLE: tuple[str, str] = _central_example()
