"""Configuration of the supervisor (the [supervisor] table of pneurob.toml).

The per-agent entries default from the registry: every agent it declares, with the
priority its manifest asks for. Each constraint is written on its field.
"""

from __future__ import annotations

from typing import Literal

import msgspec

from pneurob.agents.registry import registry
from pneurob.blackboard.config import Count, NonNegative, Positive, Table, int_between

Nice = int_between(-20, 19)


class AgentSpec(Table):
    enabled: bool = True
    # OTP restart types: permanent always, transient after an abnormal exit, temporary never
    restart: Literal["permanent", "transient", "temporary"] = "permanent"
    # Scheduling priority (nice, -20..19) the supervisor gives the process, best effort: a
    # negative value needs root or CAP_SYS_NICE and is skipped with a warning otherwise.
    nice: Nice = 0
    # 0: connect to the robot's router. Otherwise a loopback port the agent connects to
    # instead, e.g. the fault campaign's link proxy in front of the router (docs/reliability.md).
    bus_port: int_between(0, 65535) = 0


def _default_agents() -> dict[str, AgentSpec]:
    return {name: AgentSpec(nice=m.nice) for name, m in registry().items()}


class SupervisorConfig(Table):
    heartbeat_period_s: Positive = 0.1
    hang_timeout_s: Positive = 0.6  # a stopped agent silent this long is hung (issue: <= 1 s)
    unresponsive_s: Positive = 5.0  # a running but silent agent (stuck, or starved) gets this long
    start_timeout_s: Positive = 30.0  # per agent, real seconds (numba caches compile on first run)
    restart_intensity: Count = 5  # more than this many restarts ... (0: escalate at once)
    restart_period_s: Positive = 10.0  # ... within this many seconds escalates (OTP MaxR / MaxT)
    backoff_s: NonNegative = 0.05  # first restart delay, doubled per quick repeat
    backoff_max_s: NonNegative = 0.4
    grace_s: Positive = 3.0  # SIGTERM grace before SIGKILL on shutdown
    cycle_period_s: NonNegative = 0.0  # >0: publish supervisor/cycle ticks at this nominal period
    # Operation mode (thesis ch. 8): "automatic" = the serial sequence of Fig. 8, one stage
    # at a time: the supervisor asks the sonar to measure after each move (sonar mode
    # "cycle"), the estimate and the plan follow, then the move; "continuous" = automatic,
    # and after the target is reached the robot keeps looking (every continuous_period_s)
    # and walks again when the ball moves; "blackboard" = every agent runs on its own (the
    # sonar measures whenever the robot stands), the supervisor only watches the cycle.
    # The default is the blackboard (the project's architecture; every agent as it was);
    # `make run` asks for automatic, whose serial cycle is the shorter one (docs/autonomy.md).
    mode: Literal["automatic", "continuous", "blackboard"] = "blackboard"
    # Stage deadlines (ours): sense and move in robot seconds (one sonar reading is ~48
    # pings of 50 ms, ch. 4 Fig. 26; one move ~2 s of valves, ch. 6), fuse and plan in real
    # seconds (CPU work does not speed up with the time scale). What a missed deadline does:
    # supervisor/supervisor.py cycle_tick and docs/autonomy.md; the robot never moves on
    # stale data.
    sense_deadline_s: Positive = 8.0
    fuse_deadline_s: Positive = 3.0
    plan_deadline_s: Positive = 5.0
    move_deadline_s: Positive = 20.0
    continuous_period_s: Positive = 2.0  # robot s between looks once reached (continuous mode)
    nice: Nice = -5  # the supervisor's own priority: it carries the router (best effort)
    agents: dict[str, AgentSpec] = msgspec.field(default_factory=_default_agents)

    def __post_init__(self) -> None:
        if self.hang_timeout_s <= 2 * self.heartbeat_period_s:
            raise ValueError("hang_timeout_s: must exceed two heartbeat periods")
        if self.backoff_max_s < self.backoff_s:
            raise ValueError("backoff_max_s: must be >= backoff_s")
        known = registry()
        for name in self.agents:
            if name not in known:
                raise ValueError(f"agents.{name}: unknown agent; agents are {', '.join(known)}")
