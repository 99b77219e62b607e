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
from collections.abc import Mapping
from typing import Any

from samalm.state import Observation

__all__ = [
    "PROMPT_VERSION",
    "TASK_DESCRIPTION",
    "actor_messages",
    "central_messages",
    "critic_messages",
    "hybrid_reason_messages",
    "personality_text",
]

PROMPT_VERSION = "samalm-prompts/1"

try:  # the core owns T̄; this fallback only keeps the LLM layer importable without it
    from samalm.core.world_model import TASK_DESCRIPTION
except ImportError:  # pragma: no cover - exercised only before samalm.core.world_model exists
    TASK_DESCRIPTION = (
        "You are the controller of one robot in a team of robots crossing a crowd of humans. "
        "Every step you choose the robot's velocity [vx, vy] in m/s (world frame, x to the "
        "right, y up). Reach your goal quickly while keeping your social distance from every "
        "human, never colliding with humans or other robots, and never exceeding your "
        "preferred speed."
    )

Message = dict[str, str]

_TYPE_NAMES = {"mobile": "mobile robot", "dog": "robot dog", "drone": "drone"}

ACTOR_FORMAT = (
    "Answer with one JSON object and nothing else: "
    '{"vx": <number>, "vy": <number>, "reasoning": "<one short sentence>"}. '
    "vx and vy come first; reasoning is at most 120 characters."
)

AUTO_COT = (
    "Let's think step by step, briefly: where is the goal, which human is nearest, is a "
    "safer velocity given? Then give the velocity as JSON."
)

# --- few-shot examples (static; the same for every robot) ---------------------------------------

_EXAMPLE_1_USER = (
    "You are robot 0, a mobile robot: preferred speed 1.25 m/s (never faster), social "
    "distance 0.45 m.\n"
    "Observation:\n"
    "step 4, time 1.00 s\n"
    "self: position (0.00, -3.00), velocity (0.00, 1.20), goal (0.00, 4.00), "
    "distance to goal 7.00 m\n"
    "heading velocity toward the goal: (0.00, 1.25)\n"
    "humans in view: human 2 at (2.50, 1.00), distance 4.72 m, velocity (-0.30, 0.00)\n"
    "nearest human is outside your social distance\n\n"
    + AUTO_COT
)
_EXAMPLE_1_ANSWER = (
    '{"vx": 0.0, "vy": 1.25, "reasoning": "No human is close, so I take the heading velocity '
    'toward the goal."}'
)
_EXAMPLE_2_USER = (
    "You are robot 1, a robot dog: preferred speed 1.00 m/s (never faster), social "
    "distance 0.30 m.\n"
    "Observation:\n"
    "step 9, time 2.25 s\n"
    "self: position (-1.00, 0.50), velocity (0.90, 0.00), goal (4.00, 0.50), "
    "distance to goal 5.00 m\n"
    "heading velocity toward the goal: (1.00, 0.00)\n"
    "humans in view: human 4 at (-0.20, 0.60), distance 0.81 m, velocity (-0.60, 0.00)\n"
    "WARNING: human 4 is inside your social distance\n"
    "safer velocity: (0.31, -0.57)\n\n"
    + AUTO_COT
)
_EXAMPLE_2_ANSWER = (
    '{"vx": 0.31, "vy": -0.57, "reasoning": "Human 4 is too close ahead, so I take the safer '
    'velocity."}'
)
ACTOR_EXAMPLES: tuple[tuple[str, str], ...] = (
    (_EXAMPLE_1_USER, _EXAMPLE_1_ANSWER),
    (_EXAMPLE_2_USER, _EXAMPLE_2_ANSWER),
)


def personality_text(obs: Observation) -> str:
    """E_i: the robot's type, preferred speed and social distance (paper §V-A)."""
    me = obs.me
    kind = _TYPE_NAMES.get(me.type, me.type)
    return (
        f"You are robot {me.id}, a {kind}: preferred speed {me.v_pref:.2f} m/s (never faster), "
        f"social distance {me.rho_pref:.2f} m."
    )


def feedback_text(local_reason: str, global_reason: str) -> str:
    """D_i = [R_i, R̄]: why the critics rejected the previous proposal."""
    parts = ["Your previous proposal was rejected by the critics."]
    if local_reason:
        parts.append(f"Local critic: {local_reason.strip()}")
    if global_reason:
        parts.append(f"Team critic: {global_reason.strip()}")
    parts.append("Propose a better velocity.")
    return "\n".join(parts)


def actor_messages(
    obs: Observation,
    world_text: str,
    feedback: Any | None = None,
    *,
    few_shot: bool = True,
) -> list[Message]:
    """The chat of one actor query (Eq. 2). ``feedback`` has ``local_reason``/``global_reason``."""
    msgs: list[Message] = [{"role": "system", "content": TASK_DESCRIPTION + "\n\n" + ACTOR_FORMAT}]
    if few_shot:
        for user, answer in ACTOR_EXAMPLES:
            msgs.append({"role": "user", "content": user})
            msgs.append({"role": "assistant", "content": answer})
    parts = [personality_text(obs), "Observation:", world_text.strip()]
    if feedback is not None:
        parts.append("")
        parts.append(feedback_text(getattr(feedback, "local_reason", ""),
                                   getattr(feedback, "global_reason", "")))
    parts.append("")
    parts.append(AUTO_COT)
    msgs.append({"role": "user", "content": "\n".join(parts)})
    return msgs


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

_CENTRAL_EXAMPLE_USER = (
    "Robot 0 — " + _EXAMPLE_1_USER.split("\n\n")[0]
    + "\n\nRobot 1 — " + _EXAMPLE_2_USER.split("\n\n")[0]
    + "\n\n" + AUTO_COT
)
_CENTRAL_EXAMPLE_ANSWER = (
    '{"actions": [{"id": 0, "vx": 0.0, "vy": 1.25}, {"id": 1, "vx": 0.31, "vy": -0.57}], '
    '"reasoning": "Robot 0 is free and heads to its goal; robot 1 takes its safer velocity."}'
)


def central_messages(
    observations: Mapping[int, Observation],
    texts: Mapping[int, str],
    *,
    few_shot: bool = True,
) -> list[Message]:
    """One prompt with every robot's E_i and T_i; the answer lists every robot's velocity."""
    msgs: list[Message] = [
        {"role": "system", "content": TASK_DESCRIPTION + "\n\n" + CENTRAL_FORMAT}
    ]
    if few_shot:
        msgs.append({"role": "user", "content": _CENTRAL_EXAMPLE_USER})
        msgs.append({"role": "assistant", "content": _CENTRAL_EXAMPLE_ANSWER})
    blocks = []
    for rid in sorted(observations):
        obs = observations[rid]
        blocks.append(
            f"Robot {rid} — {personality_text(obs)}\nObservation:\n{texts.get(rid, '').strip()}"
        )
    ids = ", ".join(str(r) for r in sorted(observations))
    msgs.append({"role": "user", "content": "\n\n".join(blocks)
                 + f"\n\nAnswer for robots {ids}. " + AUTO_COT})
    return msgs


# --- private helpers ---------------------------------------------------------------------------


def _dist_after(px: float, py: float, ax: float, ay: float, hx: float, hy: float,
                hvx: float, hvy: float, t: float) -> float:
    return math.hypot((hx + hvx * t) - (px + ax * t), (hy + hvy * t) - (py + ay * t))
