"""Configuration: msgspec Structs loaded from TOML, with named presets.

A configuration is built in three layers, each deep-merged over the previous one:
the preset (``samalm/presets/<name>.toml``), an optional user TOML file, and dotted
``key=value`` overrides from the command line (``--set sim.humans=10``). The merged mapping is
converted once into :class:`Config`; any unknown key or out-of-range value raises
:class:`~samalm.errors.ConfigError` with a one-line message naming the key.

>>> cfg = load_config("fov90_h5_r3")
>>> cfg.sim.fov_deg, cfg.sim.humans, cfg.sim.robots
(90.0, 5, 3)
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable
from importlib import resources
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

import msgspec

from samalm.errors import ConfigError

__all__ = [
    "PRESETS",
    "ROBOT_TYPES",
    "Config",
    "CriticConfig",
    "LLMConfig",
    "RobotType",
    "RuntimeConfig",
    "SimConfig",
    "ZenohConfig",
    "load_config",
    "parse_override",
    "unset_defaults",
]

PRESETS = ("fov90_h5_r3", "fov360_h5_r3", "fov360_h10_r5")

Profile = Literal["enhanced", "faithful"]
Method = Literal["samalm", "ablation", "centralized", "orca", "goal"]
CriticMode = Literal["rule", "llm", "hybrid"]
Shield = Literal["none", "orca"]
Fallback = Literal["hold", "stop", "safe_heading"]
Dialect = Literal["auto", "json_schema", "json_object", "none"]


class RobotType(msgspec.Struct, frozen=True):
    """A robot personality of the paper (§V-A): preferred speed and social distance."""

    name: str
    v_pref: float
    rho_pref: float


# Paper §V-A. v_pref is also the type's maximum speed.
ROBOT_TYPES: dict[str, RobotType] = {
    "mobile": RobotType("mobile", v_pref=1.25, rho_pref=0.45),
    "dog": RobotType("dog", v_pref=1.0, rho_pref=0.3),
    "drone": RobotType("drone", v_pref=1.5, rho_pref=0.85),
}


# Far past what one process per robot and a chain of N - 1 hops run well (50 robots: 216 ms
# steps on 2 cores, README "Performance"), but they stop a slip of the keyboard, --robots
# 100000, from spinning on the scenario's placement and then starting 100 000 processes.
MAX_ROBOTS = 256
MAX_HUMANS = 1000


def _require(cond: bool, key: str, msg: str) -> None:
    if not cond:
        # msgspec turns a ValueError from __post_init__ into a ValidationError with the path.
        raise ValueError(f"{key}: {msg}")


def _url_problem(url: str) -> str | None:
    """Why ``url`` cannot be an endpoint, found here rather than at the first call.

    >>> _url_problem("http://h:port/v1")
    "Port could not be cast to integer value as 'port'"
    >>> _url_problem("http:///v1"), _url_problem("http://h:0"), _url_problem("http://h:1")
    ('no host', 'port 0', None)
    """
    if not url:
        return None
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        return str(exc)
    if not parts.hostname:
        return "no host"
    if port == 0:
        return "port 0"
    return None


class SimConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Ground-truth world (CrowdNav defaults: holonomic, dt 0.25 s, radius 0.3 m)."""

    scenario: Literal["circle_crossing", "square_crossing"] = "circle_crossing"
    humans: int = 5
    robots: int = 3
    fov_deg: float = 360.0
    sensor_range: float = 8.0
    dt: float = 0.25
    time_limit: float = 40.0
    circle_radius: float = 4.0
    square_width: float = 10.0
    human_radius: float = 0.3
    robot_radius: float = 0.3
    human_speed_min: float = 0.5
    human_speed_max: float = 1.2
    goal_change_prob: float = 0.02  # per human per step
    robots_visible: bool = True
    robot_types: list[str] = msgspec.field(default_factory=lambda: ["mobile", "dog", "drone"])
    orca_time_horizon: float = 5.0
    orca_neighbor_dist: float = 10.0
    orca_max_neighbors: int = 10

    def __post_init__(self) -> None:
        _require(0 <= self.humans <= MAX_HUMANS, "sim.humans", f"must be in 0..{MAX_HUMANS}")
        _require(1 <= self.robots <= MAX_ROBOTS, "sim.robots",
                 f"must be in 1..{MAX_ROBOTS} (one process per robot)")
        _require(0.0 < self.fov_deg <= 360.0, "sim.fov_deg", "must be in (0, 360]")
        _require(self.sensor_range > 0, "sim.sensor_range", "must be > 0")
        _require(self.dt > 0 and math.isfinite(self.dt), "sim.dt", "must be > 0")
        _require(self.time_limit > self.dt, "sim.time_limit", "must be > sim.dt")
        _require(self.circle_radius > 0, "sim.circle_radius", "must be > 0")
        _require(self.square_width > 0, "sim.square_width", "must be > 0")
        _require(self.human_radius > 0, "sim.human_radius", "must be > 0")
        _require(self.robot_radius > 0, "sim.robot_radius", "must be > 0")
        _require(0 < self.human_speed_min <= self.human_speed_max, "sim.human_speed_min",
                 "must satisfy 0 < human_speed_min <= human_speed_max")
        _require(0.0 <= self.goal_change_prob <= 1.0, "sim.goal_change_prob", "must be in [0, 1]")
        _require(len(self.robot_types) > 0, "sim.robot_types", "must not be empty")
        for t in self.robot_types:
            _require(t in ROBOT_TYPES, "sim.robot_types", f"unknown type {t!r}; "
                     f"expected one of {sorted(ROBOT_TYPES)}")
        _require(self.orca_time_horizon > 0, "sim.orca_time_horizon", "must be > 0")
        _require(self.orca_neighbor_dist > 0, "sim.orca_neighbor_dist", "must be > 0")
        _require(self.orca_max_neighbors >= 0, "sim.orca_max_neighbors", "must be >= 0")


class CriticConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Critics (Eq. 5, 6), fusion (Eq. 7-10) and the re-query loop (Algorithm 1)."""

    mode: CriticMode = "rule"
    k: int = 4  # long-term horizon in steps (t+k)
    n_th: int = 3  # high-risk area: more than n_th humans inside dis_s
    t_m: dict[str, float] = msgspec.field(
        default_factory=lambda: {"mobile": 30.0, "dog": 30.0, "drone": 30.0}
    )
    time_penalty_after: float = 30.0  # the "t > 30" of Eq. 6
    # The four options below default by profile (Config.__post_init__ fills them): the faithful
    # profile uses the paper's rule alone; the enhanced one adds what the decision-core tests
    # showed the fusion needs. With near-equal local scores omega ~ 1 and Z ~ mean(Q_i), so a
    # robot-robot conflict alone never lowers Z below z_th = 90 (3 robots, 20 seeds: 19 robot
    # collisions); z_th 99, a global floor of 95 and a 4-step pair check gave 17/20 successes.
    z_th: float | msgspec.UnsetType = msgspec.UNSET  # faithful 90, enhanced 99
    global_floor: float | msgspec.UnsetType | None = msgspec.UNSET  # faithful None, enhanced 95
    pair_steps: int | msgspec.UnsetType = msgspec.UNSET  # faithful 1 (t+1), enhanced 4
    human_memory_s: float | msgspec.UnsetType = msgspec.UNSET  # faithful 0, enhanced 2 s
    kappa: float = 1.0
    round_limit: int = 3  # re-query rounds after the first proposal round
    # What runs when no round committed (samalm.core.rounds.run_rounds): each robot's best
    # local proposal (the paper's reading, every profile's default, Table I's), the joint
    # action the global critic scored best, or the best local ones unless their joint action
    # fails the global critic. A scripted team, 150 episodes with and without a failed robot
    # (bench/failed_teammate.py): 12 / 3 / 2 collisions; README "At the round limit".
    bound_commit: Literal["best_local", "best_joint", "checked_local"] = "best_local"
    velocity_samples: int = 48  # for the "nearest passing velocity" hint

    def resolve(self, profile: str) -> None:
        """Fill the profile-dependent options the user left unset."""
        enhanced = profile == "enhanced"
        if self.z_th is msgspec.UNSET:
            self.z_th = 99.0 if enhanced else 90.0
        if self.global_floor is msgspec.UNSET:
            self.global_floor = 95.0 if enhanced else None
        if self.pair_steps is msgspec.UNSET:
            self.pair_steps = 4 if enhanced else 1
        if self.human_memory_s is msgspec.UNSET:
            self.human_memory_s = 2.0 if enhanced else 0.0

    def __post_init__(self) -> None:
        _require(self.k >= 1, "critic.k", "must be >= 1")
        _require(self.n_th >= 0, "critic.n_th", "must be >= 0")
        _require(self.z_th is msgspec.UNSET or self.z_th <= 100.0, "critic.z_th",
                 "must be <= 100")
        _require(self.global_floor in (None, msgspec.UNSET) or self.global_floor <= 100.0,
                 "critic.global_floor", "must be <= 100")
        _require(self.pair_steps is msgspec.UNSET or self.pair_steps >= 1, "critic.pair_steps",
                 "must be >= 1")
        _require(self.human_memory_s is msgspec.UNSET or self.human_memory_s >= 0,
                 "critic.human_memory_s", "must be >= 0")
        _require(self.kappa > 0, "critic.kappa", "must be > 0")
        _require(self.round_limit >= 0, "critic.round_limit", "must be >= 0")
        _require(self.velocity_samples >= 4, "critic.velocity_samples", "must be >= 4")
        for name, v in self.t_m.items():
            _require(name in ROBOT_TYPES, "critic.t_m", f"unknown robot type {name!r}")
            _require(v >= 0, f"critic.t_m.{name}", "must be >= 0")


class LLMConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One OpenAI-compatible endpoint. ``base_url = ""`` means the embedded model."""

    base_url: str = ""
    model: str = "smollm2-135m-instruct"
    api_key_env: str = "SAMALM_LLM_API_KEY"  # the key itself is never in config or logs
    dialect: Dialect = "auto"
    temperature: float = 0.0
    max_tokens: int = 96
    timeout_s: float = 20.0  # total budget of one call, retries included
    retries: int = 1
    seed: int = 0
    # The HTTP machinery under the httpx client: "aiohttp" (httpx-aiohttp's transport, whose
    # C parser halves the client's CPU per call) or "httpcore" (httpx's own, pure Python).
    http: Literal["aiohttp", "httpcore"] = "aiohttp"

    def __post_init__(self) -> None:
        _require(self.base_url == "" or self.base_url.startswith(("http://", "https://")),
                 "llm.base_url", "must start with http:// or https:// (or be empty)")
        problem = _url_problem(self.base_url)
        _require(problem is None, "llm.base_url", f"not a URL ({problem})")
        _require(0.0 <= self.temperature <= 2.0, "llm.temperature", "must be in [0, 2]")
        _require(self.max_tokens >= 8, "llm.max_tokens", "must be >= 8")
        _require(self.timeout_s > 0, "llm.timeout_s", "must be > 0")
        _require(self.retries >= 0, "llm.retries", "must be >= 0")


class RuntimeConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Deadlines and timing of the distributed runtime."""

    mode: Literal["lockstep", "realtime"] = "lockstep"
    step_deadline_s: float = 60.0  # the whole decision of one step (all rounds)
    round_deadline_s: float = 30.0  # one proposal/critique round
    # Simulator steps per LLM decision; "auto" (real time only): the next decision starts at
    # the first tick after the team answered the last one (samalm.runtime.pacing).
    decision_period: int | Literal["auto"] = 1
    fallback: Fallback = "safe_heading"
    realtime_rate: float = 1.0  # realtime mode: wall seconds per sim second
    sim_wait_s: float = 10.0  # robots exit when the simulator is gone this long
    # How re-queries and the decision reach the robots: "fanout" has the leader put each
    # once on the run's broadcast chain key, which every robot subscribes to (one hop
    # each); "chain" passes them down hop by hop (N-1 sequential hops, the brief's reading).
    downlink: Literal["fanout", "chain"] = "fanout"
    # How proposals reach the leader: "chain" (the paper's message chain: each robot waits
    # for the bundle of the robot below it and forwards it with its own entry, N-1
    # sequential hops) or "direct" (each robot sends its own entry to the leader, one hop).
    uplink: Literal["chain", "direct"] = "chain"
    # Lock step: the simulator sends a step's observation again to each robot whose command
    # is still missing this long after the step's first command came (or every
    # max(resend_s, step_deadline_s / 10) while none has); a robot that has commanded that
    # step answers with its command again, one without the decision asks the leader for it.
    # A lost message then costs this long, not the whole step deadline. On the re-sends
    # before any command, robots send their bundles again and ask the leader for a re-query
    # they may have missed: a lost bundle or re-query costs the tenth, not the round. 0: never.
    resend_s: float = 1.0
    # Real time: the oldest command the simulator executes, in seconds from the observation
    # it answered (a hold: from the decision it holds); an older one is replaced by
    # ``fallback`` (``stop`` where that is ``hold``), and no decision gets a budget longer
    # than this. A stalled LLM then costs fallback steering, not a stale velocity until the
    # hung call is cut (samalm.runtime.command_age). 0: no limit.
    command_max_age_s: float = 0.0
    # A robot marked failed (its liveliness token gone longer than --failed-after-s) whose
    # token comes back, a restarted process with the same id or a link that healed after the
    # lease, navigates again from where it stopped ("robot_rejoined" in the record). Off by
    # default: in an evaluation a crashed robot is a failure of its case.
    rejoin: bool = False

    def __post_init__(self) -> None:
        _require(self.step_deadline_s > 0, "runtime.step_deadline_s", "must be > 0")
        # Below 50 ms a straggler's observation would be re-sent many times per LLM call.
        _require(self.resend_s == 0 or self.resend_s >= 0.05, "runtime.resend_s",
                 "must be 0 (off) or >= 0.05")
        _require(self.round_deadline_s > 0, "runtime.round_deadline_s", "must be > 0")
        _require(self.decision_period == "auto" or self.decision_period >= 1,
                 "runtime.decision_period", "must be an integer >= 1 or \"auto\"")
        _require(self.decision_period != "auto" or self.mode == "realtime",
                 "runtime.decision_period", "\"auto\" needs runtime.mode = \"realtime\" (in lock "
                 "step every decision already gets its time)")
        _require(self.realtime_rate > 0, "runtime.realtime_rate", "must be > 0")
        _require(math.isfinite(self.command_max_age_s) and self.command_max_age_s >= 0,
                 "runtime.command_max_age_s", "must be 0 (no limit) or a number of seconds > 0")
        _require(self.command_max_age_s == 0 or self.mode == "realtime",
                 "runtime.command_max_age_s", "needs runtime.mode = \"realtime\" (in lock step "
                 "every command answers the step that executes it)")
        _require(self.sim_wait_s >= 0, "runtime.sim_wait_s", "must be >= 0")


class ZenohConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """How a process joins Zenoh. Endpoints are always explicit (no multicast scouting)."""

    mode: Literal["client", "peer", "router"] = "client"
    connect: list[str] = msgspec.field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = []
    # Optional security (deploy/zenoh/*.json5 and deploy/make-certs.sh): TLS and user/password.
    root_ca: str = ""
    cert: str = ""
    key: str = ""
    user: str = ""
    password_env: str = "SAMALM_ZENOH_PASSWORD"
    connect_timeout_ms: int = 5000

    def __post_init__(self) -> None:
        for ep in [*self.connect, *self.listen]:
            _require("/" in ep, "zenoh.connect", f"endpoint {ep!r} must look like tcp/HOST:PORT")


class Config(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """A whole run: the world, the method and how it is deployed."""

    name: str = "custom"
    method: Method = "samalm"
    profile: Profile = "enhanced"
    shield: Shield = "none"
    sim: SimConfig = msgspec.field(default_factory=SimConfig)
    critic: CriticConfig = msgspec.field(default_factory=CriticConfig)
    llm: LLMConfig = msgspec.field(default_factory=LLMConfig)
    # Per-robot endpoints override ``llm`` for that robot id (heterogeneous teams).
    robot_llm: dict[int, LLMConfig] = {}
    runtime: RuntimeConfig = msgspec.field(default_factory=RuntimeConfig)
    zenoh: ZenohConfig = msgspec.field(default_factory=ZenohConfig)

    @property
    def hints(self) -> bool:
        """Derived world-model hints (enhanced profile only)."""
        return self.profile == "enhanced"

    @property
    def few_shot(self) -> bool:
        """Few-shot examples as earlier chat turns (enhanced profile only)."""
        return self.profile == "enhanced"

    @property
    def suggest_velocity(self) -> bool:
        """Critic reasons name the nearest passing velocity (enhanced profile only)."""
        return self.profile == "enhanced"

    def llm_for(self, robot_id: int) -> LLMConfig:
        return self.robot_llm.get(robot_id, self.llm)

    def __post_init__(self) -> None:
        self.critic.resolve(self.profile)
        if self.profile == "faithful":
            _require(self.shield == "none", "shield", "the faithful profile has no shield")
        for rid in self.robot_llm:
            _require(0 <= rid < self.sim.robots, "robot_llm",
                     f"robot id {rid} outside 0..{self.sim.robots - 1}")


# ---------------------------------------------------------------------------------------------
# loading


def preset_mapping(name: str) -> dict[str, Any]:
    """The raw TOML mapping of a named preset."""
    if name not in PRESETS and name != "default":
        raise ConfigError(f"preset: unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    text = resources.files("samalm").joinpath("presets", f"{name}.toml").read_text()
    return tomllib.loads(text)


def parse_override(item: str) -> tuple[list[str], Any]:
    """Parse ``a.b.c=value``; the value is read as a TOML value, else kept as a string."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set: expected KEY=VALUE, got {item!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return [p for p in key.strip().split(".") if p], value


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _set_path(tree: dict[str, Any], path: list[str], value: Any) -> None:
    node = tree
    for part in path[:-1]:
        nxt = node.get(part)
        if not isinstance(nxt, dict):
            nxt = {}
            node[part] = nxt
        node = nxt
    node[path[-1]] = value


def _has_path(tree: dict[str, Any], path: list[str]) -> bool:
    node: Any = tree
    for part in path:
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def config_from_mapping(mapping: dict[str, Any]) -> Config:
    """Validate a mapping into :class:`Config`, raising a one-line :class:`ConfigError`."""
    try:
        return msgspec.convert(mapping, Config, strict=False)
    except msgspec.ValidationError as exc:
        raise ConfigError(_one_line(str(exc))) from None


def load_config(
    preset: str | None = "default",
    path: str | Path | None = None,
    overrides: list[str] | None = None,
) -> Config:
    """Build a :class:`Config` from a preset, a TOML file and ``key=value`` overrides."""
    return config_from_mapping(_layers(preset, path, overrides))


def unset_defaults(defaults: Iterable[str], preset: str | None = "default",
                   path: str | Path | None = None, overrides: list[str] | None = None
                   ) -> list[str]:
    """The ``key=value`` items of ``defaults`` whose keys the preset, the file and the
    overrides all leave unset: a command's own defaults, to append to its overrides (so that
    whatever the user chose still wins)."""
    mapping = _layers(preset, path, overrides)
    return [item for item in defaults if not _has_path(mapping, parse_override(item)[0])]


def _layers(preset: str | None, path: str | Path | None, overrides: list[str] | None
            ) -> dict[str, Any]:
    mapping: dict[str, Any] = preset_mapping(preset) if preset else {}
    if path is not None:
        try:
            user = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"config: file not found: {path}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"config: cannot read {path}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config: {path} is not valid TOML: {exc}") from None
        mapping = _merge(mapping, user)
    for item in overrides or []:
        keys, value = parse_override(item)
        _set_path(mapping, keys, value)
    return mapping


def _one_line(msg: str) -> str:
    # "sim.fov_deg: must be in (0, 360] - at `$.sim`" -> keep the key named once, one line.
    msg = " ".join(msg.split())
    if " - at `key` in `$" in msg:  # a table's key, as robot_llm's robot ids
        text, _, where = msg.partition(" - at `key` in `$")
        return f"{where.rstrip('`').lstrip('.')}: a key: {text}"
    if " - at `$" in msg:
        text, _, where = msg.partition(" - at `$")
        where = where.rstrip("`").lstrip(".")
        if text.startswith("Object contains unknown field `"):
            field = text.split("`")[1]
            return f"{where + '.' if where else ''}{field}: unknown key"
        if ":" in text.split(" ")[0]:
            return text
        return f"{where}: {text}" if where else text
    return msg
