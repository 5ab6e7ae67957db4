"""The physics of every vehicle one process simulates, stepped together (no I/O, no MAVLink).

A `FleetPhysics` holds one row per vehicle: position, actuated and ground
velocity, and the few fields of the PX4 state machine the physics reads at
each step (armed, offboard, setpoint, hold point, envelope).

Horizontal positions are in the swarm's world frame (the paper's 2-D dynamics,
drift and disturbance are evaluated there); the vertical axis is NED down, the
ground at z = 0 (never below), flown as PX4's position controller does: a
P-loop on an altitude target (MPC_Z_P = 1) or a vertical velocity setpoint,
clamped to the row's climb / descent limits (the climb limit ramped over
MPC_TKO_RAMP_T after leaving the ground), tracked with a first-order lag and
PX4's vertical acceleration limits. On the ground the horizontal dynamics do
not run: the vehicle sits where it landed until it is airborne. Each step is a
handful of numpy operations over all rows, so a process with 64 vehicles pays
about what a process with one pays (profiled: a lone vehicle spent 84 % of its
CPU in per-step scalar numpy and two Fresnel calls). The time-only terms of the
dynamics are computed once per step for all rows: they depend on t alone, and
the vehicles of one process share their clock and step.

`swarm.mavlink.vehicle.VehicleModel` keeps the protocol state and reads and
writes its row through properties; a lone VehicleModel is a fleet of one, so
the same code steps one vehicle or many.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Protocol

import numpy as np

from swarm.core import dynamics
from swarm.core.config import DynamicsConfig
from swarm.core.errors import ConfigError

log = logging.getLogger("swarm.vehicle")

MAX_CATCHUP_S = 5.0  # sim seconds of physics replayed after a stall, at most
Z_P = 1.0  # PX4 MPC_Z_P, 1/s: vertical velocity per metre of altitude error
TAU_Z_S = 0.5  # s: how fast the vertical velocity follows its command (PX4 SIH, measured)
SPOOLUP_S = 1.0  # PX4 COM_SPOOLUP_TIME: s from a climb command on the ground to lift-off


class PhysicsOwner(Protocol):
    """What a row's owner (a VehicleModel) gives the physics for the rare events."""

    sysid: int
    counters: Any

    def _offboard_lost(self, ts: float) -> None: ...


def wrap_pi(angle: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class FleetPhysics:
    """Rows of vehicles on one sim clock, stepped at 1 / physics_hz together.

    Arrays (N rows): x, v, ground_v (N, 2) m and m/s NED north/east; armed,
    offboard (N,) bool; setpoint, hold (N, 2); hold_gain 1/s, max_xy_velocity
    m/s, max_accel m/s^2 (inf = none), loss_timeout s, last_setpoint_t s (N,);
    yaw, yaw_rate, yaw_setpoint (NaN = none), yaw_rate_setpoint (N,) rad, rad/s;
    pos_target (N, 2) m, NaN = that row flies its velocity setpoint; hold_speed m/s, the
    hold law's speed limit.
    Vertical (N,), NED down, m and m/s: z (0 = the ground, never > 0), vz; z_target
    (NaN = fly vz_setpoint); up_limit, dn_limit m/s (climb and descent speed limits,
    positive); acc_up, acc_dn m/s^2; ramp_s s (MPC_TKO_RAMP_T), ramp_elapsed s (time
    since the climb from the ground began); land_alt1 / land_alt2 m (inf: not landing)
    and land_fast m/s: a landing descends at land_fast above land_alt1, at vz_setpoint
    below land_alt2, linear between; touchdown_t s, when the row last reached the
    ground (NaN while airborne).
    next_emit (N,) s: the earliest sim time the row's owner has something to send (its
    `VehicleModel._next_emit`; -inf: at once), so a fleet finds the vehicles with
    telemetry due in one comparison instead of asking each.
    """

    _FLOAT_ROWS = ("hold_gain", "max_xy_velocity", "max_accel", "loss_timeout",
                   "last_setpoint_t", "yaw", "yaw_rate", "yaw_setpoint", "yaw_rate_setpoint",
                   "hold_speed", "z", "vz", "z_target", "vz_setpoint", "up_limit",
                   "dn_limit", "acc_up", "acc_dn", "ramp_s", "ramp_elapsed", "land_alt1",
                   "land_alt2", "land_fast", "touchdown_t", "next_emit")
    _PAIR_ROWS = ("x", "v", "ground_v", "setpoint", "hold", "pos_target")

    def __init__(self, dynamics_config: DynamicsConfig, physics_hz: float, t0: float) -> None:
        # Acceleration limits are per row (max_accel): the shared dynamics carries none.
        self.dynamics = dynamics_config.model_copy(update={"vehicle_max_accel": None})
        self.physics_hz = float(physics_hz)
        self.dt = 1.0 / physics_hz
        self.t0 = float(t0)
        self.steps = 0
        self.owners: list[PhysicsOwner] = []
        for name in self._PAIR_ROWS:
            setattr(self, name, np.zeros((0, 2)))
        for name in self._FLOAT_ROWS:
            setattr(self, name, np.zeros(0))
        self.armed = np.zeros(0, dtype=bool)
        self.offboard = np.zeros(0, dtype=bool)

    @property
    def t(self) -> float:
        """Sim time the physics has reached, s."""
        return self.t0 + self.steps * self.dt

    def __len__(self) -> int:
        return len(self.owners)

    def add(self, owner: PhysicsOwner, *, start: tuple[float, float], dynamics_config:
            DynamicsConfig, physics_hz: float, hold_gain: float, max_xy_velocity: float,
            loss_timeout: float) -> int:
        """A new row for `owner`, at rest at `start` (m), disarmed; returns its index.

        Raises ConfigError if its dynamics or physics rate differ from the fleet's:
        the rows share one step and one set of time-only terms.
        """
        if physics_hz != self.physics_hz:
            raise ConfigError(f"vehicle {owner.sysid}: physics_hz {physics_hz} differs from "
                              f"the fleet's {self.physics_hz}; one process steps one rate")
        if dynamics_config.model_dump(exclude={"vehicle_max_accel"}) != self.dynamics.model_dump(
                exclude={"vehicle_max_accel"}):
            raise ConfigError(f"vehicle {owner.sysid}: its dynamics differ from the fleet's; "
                              "one process simulates one scenario's dynamics")
        row = len(self.owners)
        self.owners.append(owner)
        for name in self._PAIR_ROWS:
            setattr(self, name, np.vstack([getattr(self, name), np.zeros((1, 2))]))
        for name in self._FLOAT_ROWS:
            setattr(self, name, np.append(getattr(self, name), 0.0))
        self.armed = np.append(self.armed, False)
        self.offboard = np.append(self.offboard, False)
        self.x[row] = start
        self.hold[row] = start
        self.hold_gain[row] = hold_gain
        self.max_xy_velocity[row] = max_xy_velocity
        accel = dynamics_config.vehicle_max_accel
        self.max_accel[row] = np.inf if accel is None else accel
        self.loss_timeout[row] = loss_timeout
        self.last_setpoint_t[row] = -np.inf
        self.yaw_setpoint[row] = np.nan
        self.pos_target[row] = np.nan
        self.hold_speed[row] = max_xy_velocity
        self.z_target[row] = np.nan
        self.up_limit[row], self.dn_limit[row] = 3.0, 1.5  # PX4 MPC_Z_VEL_MAX_UP / _DN
        self.acc_up[row], self.acc_dn[row] = 4.0, 3.0  # PX4 MPC_ACC_UP_MAX / _DOWN_MAX
        self.ramp_s[row] = 3.0  # PX4 MPC_TKO_RAMP_T
        self.land_alt1[row] = self.land_alt2[row] = np.inf
        self.touchdown_t[row] = self.t0  # boots on the ground
        self.next_emit[row] = -np.inf
        return row

    def advance(self, now: float) -> None:
        """Integrate every row up to sim time `now` in whole steps (an earlier `now`: no-op)."""
        pending = int(math.floor((now - self.t) / self.dt + 1e-9))
        if pending <= 0:
            return
        cap = max(int(MAX_CATCHUP_S / self.dt), 1)
        if pending > cap:
            # The process was stalled (suspended, overloaded): rather than burn CPU
            # replaying the gap, time jumps over it, the vehicles standing still.
            skipped = pending - cap
            self.t0 += skipped * self.dt
            pending = cap
            for owner in self.owners:
                owner.counters["physics_steps_skipped"] += skipped
            log.warning("vehicles %s: physics %.2f s behind; skipped",
                        ",".join(str(o.sysid) for o in self.owners), skipped * self.dt)
        armed_any = self.armed.copy()
        if not np.count_nonzero(armed_any):
            self._idle_steps(pending)
            return
        if pending == 1:  # the usual case: scalar arithmetic beats numpy on one step
            increments = [dynamics.time_terms_increment(self.dynamics, self.t, self.dt)]
        else:
            increments = dynamics.time_terms_increments(self.dynamics, self.t, self.dt, pending)
        yaw_steps = np.zeros(len(self.owners))
        self._refresh_flags()
        for k in range(pending):
            ts = self.t
            if ts > self._next_loss:  # some vehicle's setpoints stopped
                self._apply_offboard_loss(ts)
                self._refresh_flags()
            self._step(ts, float(increments[k]))
            yaw_steps += self.armed & self.offboard
            self.steps += 1
        self._integrate_yaw(yaw_steps, armed_any)

    def hold_loss_clocks(self, sim_s: float) -> None:
        """Add sim_s to every row's last setpoint time: the process was stalled (not
        reading its sockets) for that long, so that silence is not the offboard
        program's (its setpoints are queued in the socket, unread)."""
        self.last_setpoint_t += sim_s

    def _idle_steps(self, pending: int) -> None:
        """Nobody armed: time passes, nothing moves (a disarmed PX4 in OFFBOARD without
        setpoints stays in OFFBOARD: its offboard-loss failsafe needs it armed)."""
        self.steps += pending
        self.v[:] = 0.0
        self.ground_v[:] = 0.0
        self.vz[:] = 0.0

    def _apply_offboard_loss(self, ts: float) -> None:
        """PX4's COM_OF_LOSS_T at sim time ts: armed rows in OFFBOARD whose setpoints stopped."""
        lost = self.offboard & self.armed & (ts - self.last_setpoint_t > self.loss_timeout)
        for row in np.flatnonzero(lost):
            self.owners[row]._offboard_lost(ts)
            self.next_emit[row] = -np.inf  # what it queued (the failsafe's words) is due

    def _refresh_flags(self) -> None:
        """Facts that hold for every step until a row's state changes (read once, not per
        step: numpy reductions cost microseconds each)."""
        n = len(self.owners)
        self._all_armed = np.count_nonzero(self.armed) == n
        self._all_offboard = np.count_nonzero(self.offboard) == n
        self._accel_limited = bool(np.count_nonzero(np.isfinite(self.max_accel)))
        self._any_pos_target = bool(np.count_nonzero(~np.isnan(self.pos_target)))
        self._any_landing = bool(np.count_nonzero(np.isfinite(self.land_alt2)))
        # Whether some row's take-off ramp may still be running; read per advance (a row
        # that lands and climbs again within one advance's steps keeps its ramp done).
        self._ramping = bool(np.count_nonzero(self.ramp_elapsed < SPOOLUP_S + self.ramp_s))
        self._touchdown_clear = not np.count_nonzero(~np.isnan(self.touchdown_t))
        if n and self._all_armed and self._all_offboard:  # a fleet in flight: no mask
            self._next_loss = float((self.last_setpoint_t + self.loss_timeout).min())
            return
        flying = self.offboard & self.armed
        if np.count_nonzero(flying):
            self._next_loss = float(np.min(np.where(
                flying, self.last_setpoint_t + self.loss_timeout, np.inf)))
        else:
            self._next_loss = math.inf

    def _commands(self) -> np.ndarray:
        """(N, 2) velocity each row flies: in OFFBOARD its velocity setpoint plus, on an
        axis given a position, the P-law toward it (PX4 offboard: per axis, a position
        where given, else a velocity); else the hold law toward the hold point."""
        if self._all_offboard and not self._any_pos_target:
            return self.setpoint
        offboard_u = self.setpoint
        if self._any_pos_target:
            to_target = self.hold_gain[:, None] * (self.pos_target - self.x)
            offboard_u = self.setpoint + np.where(np.isnan(to_target), 0.0, to_target)
            offboard_u = _limit(offboard_u, self.max_xy_velocity)
        if self._all_offboard:
            return offboard_u
        hold_u = _limit(self.hold_gain[:, None] * (self.hold - self.x), self.hold_speed)
        return np.where(self.offboard[:, None], offboard_u, hold_u)

    def _vertical(self, ts: float) -> None:
        """One step of the vertical axis of every armed row (see the class docstring)."""
        dt, z = self.dt, self.z
        vz_sp = self.vz_setpoint
        if self._any_landing:
            landing = np.isfinite(self.land_alt2)
            # rows not landing hold inf in both (inf - inf: a NaN and a RuntimeWarning)
            low = np.where(landing, self.land_alt2, 0.0)
            span = np.maximum(np.where(landing, self.land_alt1, 1.0) - low, 1e-9)
            frac = np.clip((-z - low) / span, 0.0, 1.0)
            vz_sp = np.where(landing, vz_sp + (self.land_fast - vz_sp) * frac, vz_sp)
        target = self.z_target
        command = np.clip(np.where(np.isnan(target), vz_sp, Z_P * (target - z)),
                          -self.up_limit, self.dn_limit)
        climb = command < 0.0
        if self._ramping:
            # PX4's take-off: the motors spool up, then the climb is ramped in over
            # MPC_TKO_RAMP_T (measured: 5 m at 1 m/s from the ground took PX4 SIH ~9 s).
            ramp = np.clip((self.ramp_elapsed + dt - SPOOLUP_S)
                           / np.maximum(self.ramp_s, dt), 0.0, 1.0)
            command = np.where(climb, command * ramp, command)
        change = np.clip((command - self.vz) * (dt / TAU_Z_S), -self.acc_up * dt,
                         self.acc_dn * dt)
        vz_next = self.vz + change
        z_next = z + vz_next * dt
        armed = self.armed
        # Disarmed rows stay where they are: on the ground, as far as this test goes.
        highest = z_next.max() if self._all_armed else np.where(armed, z_next, 0.0).max()
        if highest < 0.0:  # every row in the air: no ground contact to handle
            if not self._touchdown_clear:
                self.touchdown_t[:] = np.nan
                self._touchdown_clear = True
            self.ramp_elapsed += dt
        else:
            on_ground = z_next >= 0.0
            z_next = np.where(on_ground, 0.0, z_next)
            vz_next = np.where(on_ground & (vz_next > 0.0), 0.0, vz_next)
            arrived = on_ground & ((z < 0.0) | np.isnan(self.touchdown_t))
            self.touchdown_t[:] = np.where(
                on_ground, np.where(arrived, ts + dt, self.touchdown_t), np.nan)
            self._touchdown_clear = False
            self.ramp_elapsed[:] = np.where(armed & (climb | ~on_ground),
                                            self.ramp_elapsed + dt, 0.0)
        if self._all_armed:
            self.z[:] = z_next
            self.vz[:] = vz_next
        else:
            self.z[:] = np.where(armed, z_next, z)
            self.vz[:] = np.where(armed, vz_next, 0.0)

    def _step(self, ts: float, time_increment: float) -> None:
        airborne = self.z < 0.0  # the horizontal dynamics run only off the ground
        self._vertical(ts)
        x_next, v_next = dynamics.step(
            self.dynamics, self.x, self.v, self._commands(), ts, self.dt,
            max_accel=self.max_accel[:, None] if self._accel_limited else None,
            time_increment=time_increment)
        if not math.isfinite(float(x_next.sum() + v_next.sum())):
            # Cannot happen with bounded setpoints; if it does, that vehicle stands
            # still rather than report a non-finite position.
            finite = np.isfinite(x_next).all(axis=1) & np.isfinite(v_next).all(axis=1)
            for row in np.flatnonzero(~finite):
                self.owners[row].counters["physics_nonfinite"] += 1
            x_next[~finite] = self.x[~finite]
            v_next[~finite] = 0.0
        moving_rows = self.armed & airborne
        if np.count_nonzero(moving_rows) == len(self.owners):
            self.ground_v[:] = (x_next - self.x) / self.dt
            self.v[:] = v_next
            self.x[:] = x_next
            return
        moving = moving_rows[:, None]
        self.ground_v[:] = np.where(moving, (x_next - self.x) / self.dt, 0.0)
        self.v[:] = np.where(moving, v_next, 0.0)
        self.x[:] = np.where(moving, x_next, self.x)

    def _integrate_yaw(self, yaw_steps: np.ndarray, armed_any: np.ndarray) -> None:
        """Yaw after the steps: a yaw setpoint is held, else the yaw rate integrates over
        the OFFBOARD steps; out of OFFBOARD the rate is 0 (PX4 holds the heading)."""
        has_setpoint = ~np.isnan(self.yaw_setpoint)
        if not (np.count_nonzero(has_setpoint) or np.count_nonzero(self.yaw_rate_setpoint)
                or np.count_nonzero(self.yaw_rate)):
            return  # velocity-only setpoints (type_mask 3527): the heading does not change
        turned = yaw_steps > 0
        integrated = wrap_pi(self.yaw + self.yaw_rate_setpoint * self.dt * yaw_steps)
        self.yaw[:] = np.where(turned, np.where(has_setpoint, self.yaw_setpoint, integrated),
                               self.yaw)
        flying_offboard = self.offboard & self.armed
        rate = np.where(flying_offboard, np.where(has_setpoint, 0.0, self.yaw_rate_setpoint), 0.0)
        self.yaw_rate[:] = np.where(armed_any, rate, self.yaw_rate)


def _limit(u: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """(N, 2) velocities scaled down to norm speed (N,) each, keeping their direction."""
    norm = np.hypot(u[:, 0], u[:, 1])
    return u * np.minimum(1.0, speed / np.maximum(norm, 1e-300))[:, None]


class Row:
    """A descriptor: attribute `name` of a VehicleModel stored in its fleet's row.

    Scalars read back as Python floats (or bool); pairs as a (1, 2) view of the row.
    """

    def __init__(self, array: str, kind: str = "float") -> None:
        self.array = array
        self.kind = kind

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, model: Any, owner: type | None = None) -> Any:
        if model is None:
            return self
        values = getattr(model._physics, self.array)
        row = model._row
        if self.kind == "pair":
            return values[row:row + 1]
        if self.kind == "bool":
            return bool(values[row])
        return float(values[row])

    def __set__(self, model: Any, value: Any) -> None:
        values = getattr(model._physics, self.array)
        if self.kind == "pair":
            values[model._row] = np.asarray(value, dtype=float).reshape(2)
        else:
            values[model._row] = value


__all__ = ["MAX_CATCHUP_S", "SPOOLUP_S", "TAU_Z_S", "Z_P", "FleetPhysics", "PhysicsOwner",
           "Row", "wrap_pi"]
