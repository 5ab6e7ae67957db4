"""PX4 SITL in the loop: find a PX4 SITL build, make it runnable, plan and start its instances.

A PX4 SITL build here is a directory holding ``bin/px4`` (the PX4 binary built for
``px4_sitl_sih``, whose SIH simulator runs the quadrotor inside the PX4 process: no
Gazebo) and ``etc/`` (the ROMFS tree PX4 reads at boot: ``etc/init.d-posix/rcS`` and
the scripts it sources). It is found from ``--px4 DIR`` or the environment variable
``PX4_SITL_DIR`` (``find_build``).

PX4 does not always run from the build as it is shipped: its ``bin/px4-<command>``
aliases must be symlinks to ``px4`` (rcS calls ``px4-param`` and the like; a copied or
archived tree may hold them as plain files saying ``px4``), and from instance 10 on
rcS points every instance's offboard link at one port, 14549. ``runnable_copy`` makes
one copy per build in a cache directory, keyed by the build's contents (a changed
build is copied again): aliases restored as symlinks, and the offboard port patched to
14540 + i for every instance (``patch_offboard_ports``), so that a swarm of 10 or more
agents gives each agent its own port.

Instance i of a launch (``Px4Instance``, planned by the pure ``plan_instances``):

- ``bin/px4 -d -i N -w WORKDIR ETC`` with N = first + i, in a working directory of its
  own inside the run directory, emptied before each launch (a fresh start: PX4 keeps
  its parameters and mission there between runs), the ULog logger off;
- its home (``PX4_HOME_LAT`` / ``_LON`` / ``_ALT``): the agent's start position in the
  swarm frame carried to latitude and longitude from the scenario's ``[world] origin``
  (``swarm.core.geodesy.from_ned``), on the ground at the origin's altitude. PX4 stores
  the SIH location in float32 parameters (degrees): the start it flies from is the one
  asked for to within about 2e-6 deg of latitude and 8e-6 deg of longitude (~0.2 m and
  ~0.7 m near 30 deg N), and the agent's world frame is read from the vehicle's own
  HOME_POSITION, so this offset is in the start, not in the frame;
- ports (PX4 binds 0.0.0.0, sends to 127.0.0.1): it listens for its offboard API on
  14580 + N and sends that link to 14540 + N; its GCS link listens on 18570 + N. The
  conventions overlap from N = 40 (14540 + 40 = 14580), the first instance's port.

- its MAVLink system id is its agent's id (PX4's own would be N + 1).

The launcher (``swarm.app.launcher``, ``--vehicles px4``) empties the working
directories (``fresh_workdirs``) and starts each instance as a member of the launch's
ProcessGroup from ``Px4Instance.args`` and ``env``. PX4 exits on SIGINT and SIGTERM, so
it stops with the group like any member. Its readiness (estimator settled, a home) is
read over MAVLink by the agent; the launcher needs only that the process is up, and
refuses instance numbers whose ports are taken (``require_free``: a PX4 of that number
running already).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import socket
import stat
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from swarm.core.errors import ConfigError
from swarm.core.geodesy import Geodetic, from_ned

#: The environment variable naming a PX4 SITL build when --px4 is not given.
ENV_VAR = "PX4_SITL_DIR"
#: Where PX4 SITL instance N sends its offboard (API) link: 127.0.0.1:OFFBOARD_PORT + N.
OFFBOARD_PORT = 14540
#: Where instance N listens for its offboard link: VEHICLE_PORT + N.
VEHICLE_PORT = 14580
#: Where instance N listens for a ground station (QGroundControl): GCS_PORT + N.
GCS_PORT = 18570
#: Instances 0 .. MAX_INSTANCES - 1 have ports of their own (see the module docstring).
MAX_INSTANCES = VEHICLE_PORT - OFFBOARD_PORT
#: The SIH quadrotor (airframe 10040_sihsim_quadx), simulated inside the PX4 process.
SIH_ENV = {"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim"}
#: What the runnable copy's startup script is, relative to the build.
MAVLINK_RC = Path("etc/init.d-posix/px4-rc.mavlink")
#: Files a build must hold, relative to it.
REQUIRED = (Path("bin/px4"), Path("etc/init.d-posix/rcS"), MAVLINK_RC)

# rcS's line sending every instance from 10 on to one offboard port (14549).
_SHARED_PORT_LINE = re.compile(
    r'^[ \t]*\[ "\$px4_instance" -gt 9 \] && udp_offboard_port_remote=14549.*$', re.MULTILINE)
_PATCH_COMMENT = (
    "# odor-swarm: every instance sends its offboard link to 14540 + i, also from i = 10\n"
    "# on (PX4 sends those to one port, 14549), so that each agent of a swarm of 10 or\n"
    "# more has a port of its own; the ports overlap only from instance 40 on.")
_COMPLETE = ".complete"  # written last into a runnable copy: the copy is whole


def find_build(px4_dir: str | Path | None = None,
               environ: Mapping[str, str] | None = None) -> Path:
    """The PX4 SITL build of --px4 DIR, else of $PX4_SITL_DIR, checked (``check_build``).
    ConfigError if neither names one, or naming what the build lacks."""
    environ = os.environ if environ is None else environ
    if px4_dir is None or str(px4_dir) == "":
        px4_dir = environ.get(ENV_VAR) or None
        if px4_dir is None:
            raise ConfigError(f"--px4: no PX4 SITL build given (pass --px4 DIR or set "
                              f"{ENV_VAR}); DIR holds bin/px4 and etc/")
    return check_build(Path(px4_dir))


def check_build(build: Path) -> Path:
    """build, resolved, if it holds bin/px4 (a file) and etc/init.d-posix/{rcS,
    px4-rc.mavlink}; ConfigError naming the directory and what is missing otherwise."""
    build = Path(build).expanduser()
    if not build.is_dir():
        raise ConfigError(f"--px4: {build} is not a directory (a PX4 SITL build: bin/px4, etc/)")
    missing = [str(p) for p in REQUIRED if not (build / p).is_file()]
    if missing:
        raise ConfigError(f"--px4: {build} is not a PX4 SITL build: missing {', '.join(missing)}")
    return build.resolve()


def build_key(build: Path) -> str:
    """A digest of the build's bin/ and etc/ (every file's path, kind and content): the
    name of its runnable copy, so that a changed build is copied again."""
    digest = hashlib.sha256()
    for path in sorted(p for top in ("bin", "etc") for p in (build / top).rglob("*")):
        rel = path.relative_to(build).as_posix()
        if path.is_symlink():
            digest.update(f"L {rel} {os.readlink(path)}\n".encode())
        elif path.is_file():
            digest.update(f"F {rel} {path.stat().st_size}\n".encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def default_cache_dir(environ: Mapping[str, str] | None = None) -> Path:
    """$XDG_CACHE_HOME/odor-swarm/px4-sitl, or ~/.cache/odor-swarm/px4-sitl."""
    environ = os.environ if environ is None else environ
    base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "odor-swarm" / "px4-sitl"


def patch_offboard_ports(rc_text: str, name: str = str(MAVLINK_RC)) -> str:
    """rc_text (PX4's px4-rc.mavlink) with the line that sends instances 10 and up to port
    14549 replaced by a comment, so that instance i sends to 14540 + i. Text without that
    port is returned as it is; ConfigError (naming the file) if it names 14549 in a line
    this does not recognise."""
    if "14549" not in rc_text.replace(_PATCH_COMMENT, ""):  # none, or patched already
        return rc_text
    patched, count = _SHARED_PORT_LINE.subn(_PATCH_COMMENT, rc_text)
    if count == 0 or "14549" in patched.replace(_PATCH_COMMENT, ""):
        raise ConfigError(f"{name}: sends offboard traffic to 14549 in a line not recognised; "
                          "instances 10 and up would share one port")
    return patched


def restore_aliases(bin_dir: Path) -> int:
    """Replace each bin/px4-<command> that is a plain file saying "px4" (an alias whose
    symlink was flattened) by a symlink to px4; returns how many were replaced."""
    count = 0
    for path in sorted(bin_dir.glob("px4-*")):
        if path.is_symlink() or not path.is_file() or path.stat().st_size > 16:
            continue
        if path.read_bytes().strip() == b"px4":
            path.unlink()
            path.symlink_to("px4")
            count += 1
    return count


def runnable_copy(build: Path, cache_dir: Path | None = None) -> Path:
    """A copy of build that PX4 runs from (see the module docstring), made once per build
    content in cache_dir (default ``default_cache_dir()``); returns its directory. Safe
    against another launch copying the same build at the same time: a copy is made
    aside and renamed into place whole."""
    build = check_build(build)
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = root / build_key(build)
    if (target / _COMPLETE).is_file():
        return target
    root.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{target.name}-", dir=root))
    try:
        for top in ("bin", "etc"):
            shutil.copytree(build / top, work / top, symlinks=True)
        for path in [work, *work.rglob("*")]:  # a read-only build gives read-only copies
            if not path.is_symlink():
                path.chmod(path.stat().st_mode | stat.S_IWUSR)
        restore_aliases(work / "bin")
        px4 = work / "bin" / "px4"
        px4.chmod(px4.stat().st_mode | stat.S_IXUSR)
        rc = work / MAVLINK_RC
        rc.write_text(patch_offboard_ports(rc.read_text(), str(build / MAVLINK_RC)))
        (work / _COMPLETE).write_text(f"{build}\n")
        try:
            work.rename(target)
        except OSError:  # another launch put its copy there first
            if not (target / _COMPLETE).is_file():
                raise
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)
    return target


def px4_home(origin: Geodetic, start: tuple[float, float]) -> Geodetic:
    """The home of a vehicle whose start is (north, east) m in the swarm frame anchored at
    origin: on the ground at the origin's altitude, degrees and m AMSL."""
    north, east = (float(v) for v in start)
    return from_ned(origin, north, east, 0.0)


@dataclass(frozen=True)
class Px4Instance:
    """One PX4 SITL instance of a launch: agent agent_id's vehicle.

    instance: PX4's instance number N (its -i; its MAVLink system id is agent_id, not
    PX4's N + 1); home: where it boots (degrees, m AMSL); workdir: its working directory
    (parameters, dataman)."""

    agent_id: int
    instance: int
    home: Geodetic
    workdir: Path

    @property
    def name(self) -> str:
        """The member's name in the launch (its console in logs/NAME.log)."""
        return f"px4-{self.agent_id}"

    @property
    def offboard_port(self) -> int:
        """Where PX4 sends its offboard link (the agent binds 127.0.0.1 here)."""
        return OFFBOARD_PORT + self.instance

    @property
    def vehicle_port(self) -> int:
        """Where PX4 listens for its offboard link (the agent's --vehicle)."""
        return VEHICLE_PORT + self.instance

    @property
    def gcs_port(self) -> int:
        """Where PX4 listens for a ground station (a second MAVLink reader)."""
        return GCS_PORT + self.instance

    def args(self, runnable: Path) -> tuple[str, ...]:
        """PX4's arguments after the program (runnable/bin/px4): daemon mode (no console
        shell on stdin), this instance, its working directory, the ROMFS tree."""
        return ("-d", "-i", str(self.instance), "-w", str(self.workdir),
                str(Path(runnable) / "etc"))

    def env(self) -> dict[str, str]:
        """PX4's environment: the SIH quadrotor, its home, the logger off
        (SDLOG_BACKEND 0: no ULog file of every flight in the run directory), and the agent's
        id as its MAVLink system id (rcS sets N + 1 first, then applies PX4_PARAM_*): the
        agent's link addresses the vehicle by the agent's id, whatever the instance."""
        return {**SIH_ENV, "PX4_PARAM_SDLOG_BACKEND": "0",
                "PX4_PARAM_MAV_SYS_ID": str(self.agent_id),
                "PX4_HOME_LAT": f"{self.home.lat:.9f}", "PX4_HOME_LON": f"{self.home.lon:.9f}",
                "PX4_HOME_ALT": f"{self.home.alt:.3f}"}


def plan_instances(sc, first: int, workdirs: Path,
                   agent_ids: list[int] | None = None) -> list[Px4Instance]:
    """The PX4 instances of scenario sc (pure): agent k (1-based) on instance first + k - 1,
    booting at its start (sc.initial_positions, north and east m) from sc.world.origin,
    working in workdirs/<instance>. agent_ids: only those agents (default: every one).
    ConfigError naming --px4-instance if an instance would fall outside 0..39."""
    n = sc.n_agents
    if first < 0 or first + n > MAX_INSTANCES:
        raise ConfigError(
            f"--px4-instance: instances {first}..{first + n - 1} for {n} agents; PX4 SITL's "
            f"ports are its own only for instances 0..{MAX_INSTANCES - 1} (from "
            f"{MAX_INSTANCES} on, {OFFBOARD_PORT} + N is instance 0's {VEHICLE_PORT})")
    origin = Geodetic(*sc.world.origin)
    ids = range(1, n + 1) if agent_ids is None else agent_ids
    return [Px4Instance(aid, first + aid - 1, px4_home(origin, sc.initial_positions[aid - 1]),
                        Path(workdirs) / str(first + aid - 1)) for aid in ids]


def busy_ports(instances: list[Px4Instance]) -> list[int]:
    """The instances' listening ports (offboard and GCS) another process holds now: a PX4
    instance of that number already running, most likely."""
    busy = []
    for inst in instances:
        for port in (inst.vehicle_port, inst.gcs_port):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("0.0.0.0", port))
                except OSError:
                    busy.append(port)
    return busy


def fresh_workdirs(instances: list[Px4Instance]) -> None:
    """Empty (or make) each instance's working directory: PX4 boots with its defaults
    and the environment's parameters, not the last run's."""
    for inst in instances:
        shutil.rmtree(inst.workdir, ignore_errors=True)
        inst.workdir.mkdir(parents=True)


def require_free(instances: list[Px4Instance]) -> None:
    """ConfigError naming the instances whose ports are held (PX4 instances of those
    numbers running already: stop them, or choose others with --px4-instance)."""
    busy = set(busy_ports(instances))
    taken = [inst.instance for inst in instances
             if inst.vehicle_port in busy or inst.gcs_port in busy]
    if taken:
        raise ConfigError(
            f"--px4-instance: PX4 instance(s) {taken} have their ports in use "
            f"({', '.join(str(p) for p in sorted(busy))}): another PX4 of that number is "
            "running; stop it or start the swarm's at another --px4-instance")


__all__ = [
    "ENV_VAR",
    "GCS_PORT",
    "MAVLINK_RC",
    "MAX_INSTANCES",
    "OFFBOARD_PORT",
    "REQUIRED",
    "SIH_ENV",
    "VEHICLE_PORT",
    "Px4Instance",
    "build_key",
    "busy_ports",
    "check_build",
    "default_cache_dir",
    "find_build",
    "fresh_workdirs",
    "patch_offboard_ports",
    "plan_instances",
    "px4_home",
    "require_free",
    "restore_aliases",
    "runnable_copy",
]
