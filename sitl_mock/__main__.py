"""``sitl-mock`` / ``python -m sitl_mock``: run the mock vehicle as a standalone process.

Standard input takes operator commands while it runs (one per line): ``override [MODE]``
(pilot takes over), ``blackout SECONDS``, ``prearm REASON`` / ``prearm`` (clear), ``status``,
``report [PATH]``, ``quit``. SIGINT/SIGTERM stop it cleanly and write the report.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import signal
import sys
import threading
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from companion.errors import ConfigError
from sitl_mock import rc
from sitl_mock.config import MockConfig, read_signing_key
from sitl_mock.dynamics import PERSONALITY_DYNAMICS, DynamicsParams
from sitl_mock.faults import Direction, FaultConfig
from sitl_mock.flightstack import StackConfig
from sitl_mock.obstacle_publisher import TrackFaults, TrackPublishConfig, ZenohOptions
from sitl_mock.scenario_loader import load_scenario
from sitl_mock.vehicle import MockVehicle

logger = logging.getLogger("sitl_mock")
_DYN = DynamicsParams()
_CFG = MockConfig()


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1", int(port))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from None


def _triple(text: str) -> tuple[float, float, float]:
    try:
        a, b, c = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected three comma-separated numbers, got {text!r}"
        ) from None
    if not all(math.isfinite(v) for v in (a, b, c)):
        raise argparse.ArgumentTypeError(f"values must be finite, got {text!r}")
    return a, b, c


def _window(text: str) -> tuple[float, float]:
    try:
        start, end = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:END seconds, got {text!r}") from None
    return start, end


def _param(text: str) -> tuple[str, float]:
    name, _, value = text.partition("=")
    try:
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


def _dynamics(args: argparse.Namespace) -> DynamicsParams:
    """The personality's response, with what the command line overrides."""
    base = PERSONALITY_DYNAMICS[args.autopilot]
    return replace(
        base,
        tau_s=base.tau_s if args.tau is None else args.tau,
        tau_z_s=base.tau_z_s if args.tau_z is None else args.tau_z,
        delay_s=base.delay_s if args.delay is None else args.delay,
        vel_error_std_m_s=base.vel_error_std_m_s if args.vel_error is None else args.vel_error,
        vel_error_z_std_m_s=(
            base.vel_error_z_std_m_s if args.vel_error_z is None else args.vel_error_z
        ),
        max_accel_xy_m_s2=args.max_accel,
    )


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog="sitl-mock",
        description="Run a mock PX4 / ArduCopter multirotor over MAVLink 2 (UDP, optional TCP).",
        epilog="stdin commands: override [MODE] | blackout SECONDS | prearm [REASON] | status | "
        "report [PATH] | quit",
    )
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument(
        "--udp-listen",
        type=_address,
        default=("127.0.0.1", 14580),
        help="HOST:PORT to bind (default 127.0.0.1:14580)",
    )
    p.add_argument(
        "--udp-target",
        type=_address,
        action="append",
        help="HOST:PORT to stream to (repeatable; default 127.0.0.1:14540)",
    )
    p.add_argument("--no-udp-target", action="store_true", help="only answer peers that send to us")
    p.add_argument(
        "--tcp-listen",
        type=_address,
        default=None,
        help="HOST:PORT of a TCP server (e.g. 127.0.0.1:5760)",
    )
    p.add_argument(
        "--speed", type=float, default=1.0, help="sim-time speed-up factor (default 1: real time)"
    )
    p.add_argument("--physics-hz", type=float, default=100.0)
    p.add_argument("--home", type=_triple, default=None, help="LAT,LON,ALT_AMSL_M of home")
    p.add_argument(
        "--scenario", type=Path, default=None, help="scenario YAML (start, goal, obstacles)"
    )
    p.add_argument(
        "--scenario-clock",
        choices=("boot", "at-start", "world"),
        default="boot",
        help="obstacle script time from mock start (boot, default), from the moment the "
        "vehicle is first airborne within 0.5 m of the scenario's start (at-start), or from "
        "the UTC instant --world-epoch-utc-ns shared with other processes (world)",
    )
    p.add_argument(
        "--world-epoch-utc-ns",
        type=int,
        default=None,
        help="with --scenario-clock world: UTC (ns since 1970) of script time 0",
    )
    p.add_argument(
        "--report", type=Path, default=None, help="write the JSON flight report here on exit"
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this many sim seconds")
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        help="NAME=VALUE autopilot parameter (repeatable)",
    )
    p.add_argument("--prearm-failure", default=None, help="refuse arming with this reason")
    p.add_argument(
        "--no-rc",
        action="store_true",
        help="no pilot RC link (default: a transmitter lying idle, throttle at its bottom)",
    )
    p.add_argument("--wind", type=_triple, default=(0.0, 0.0, 0.0), help="wind N,E,D in m/s")
    p.add_argument("--gust-std", type=float, default=0.0, help="gust standard deviation, m/s")
    p.add_argument("--pos-noise", type=float, default=0.0, help="reported-position noise std, m")
    p.add_argument(
        "--tau",
        type=float,
        default=None,
        help="horizontal velocity time constant, s (default: the personality's, px4 1.1, "
        "ardupilot 0.5)",
    )
    p.add_argument(
        "--tau-z",
        type=float,
        default=None,
        help="vertical velocity time constant, s (default: the personality's, 0.21 / 0.34)",
    )
    p.add_argument(
        "--delay",
        type=float,
        default=None,
        help="command delay, s (default: the personality's, 0.05 / 0.18)",
    )
    p.add_argument(
        "--vel-error",
        type=float,
        default=None,
        help="std of the autopilot's velocity-estimate error per horizontal axis, m/s (default "
        "0; PX4 SIH's EKF2: 0.2)",
    )
    p.add_argument(
        "--vel-error-z",
        type=float,
        default=None,
        help="the same vertically, m/s (default 0; PX4 SIH's EKF2: 0.15)",
    )
    p.add_argument(
        "--max-accel",
        type=float,
        default=_DYN.max_accel_xy_m_s2,
        help="horizontal acceleration limit, m/s^2",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (noise, faults)")
    faults = p.add_argument_group("link faults (per datagram, UDP)")
    faults.add_argument("--loss", type=float, default=0.0, help="loss probability 0..1")
    faults.add_argument("--latency-ms", type=float, default=0.0)
    faults.add_argument("--jitter-ms", type=float, default=0.0)
    faults.add_argument("--duplicate", type=float, default=0.0, help="duplication probability")
    faults.add_argument(
        "--reorder", type=float, default=0.0, help="probability of holding a datagram back"
    )
    faults.add_argument(
        "--corrupt", type=float, default=0.0, help="probability of flipping one byte"
    )
    faults.add_argument(
        "--blackout",
        type=_window,
        action="append",
        default=[],
        help="START:END sim seconds without any link (repeatable)",
    )
    faults.add_argument("--fault-direction", choices=[d.value for d in Direction], default="both")
    tracks = p.add_argument_group(
        "obstacle tracks over Zenoh (off unless a --zenoh-* option is given)"
    )
    tracks.add_argument("--zenoh-mode", choices=("peer", "client"), default=None)
    tracks.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh locator to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    tracks.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh locator to connect to (repeatable)",
    )
    tracks.add_argument(
        "--zenoh-multicast",
        choices=("on", "off"),
        default=None,
        help="multicast scouting (default: the config file's, else Zenoh's: on)",
    )
    tracks.add_argument(
        "--zenoh-config", type=Path, default=None, help="full Zenoh JSON5 config file"
    )
    tracks.add_argument(
        "--track-rate-hz", type=float, default=None, help="publications per sim second (20)"
    )
    tracks.add_argument("--track-prefix", default=None, help="key prefix (blf)")
    tracks.add_argument("--track-source", default=None, help="track source and key chunk (sim)")
    tracks.add_argument(
        "--track-delay-ms", type=float, default=None, help="added delay, wall ms (stamp kept)"
    )
    tracks.add_argument(
        "--track-drop", type=float, default=None, help="probability a track sample is dropped"
    )
    tracks.add_argument(
        "--track-noise-m", type=float, default=None, help="position noise std per axis, m"
    )
    tracks.add_argument(
        "--track-no-velocity",
        action="store_true",
        help="omit vel_ned_m_s (the receiver estimates it)",
    )
    tracks.add_argument(
        "--track-no-covariance",
        action="store_true",
        help="with --track-noise-m, do not send the noise's covariance",
    )
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        help="MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase)",
    )
    p.add_argument(
        "--no-stdin", action="store_true", help="do not read operator commands from stdin"
    )
    p.add_argument("--log-level", default="INFO")
    return p


_TRACK_OPTIONS = (
    "track_rate_hz",
    "track_prefix",
    "track_source",
    "track_delay_ms",
    "track_drop",
    "track_noise_m",
)


def tracks_from_args(args: argparse.Namespace) -> TrackPublishConfig | None:
    """The track publisher's config, or None when no Zenoh option was given.

    Raises:
        ValueError: a track option without any Zenoh option, or a bad value.
    """
    zenoh_given = (
        args.zenoh_mode is not None
        or args.zenoh_listen
        or args.zenoh_connect
        or args.zenoh_multicast is not None
        or args.zenoh_config is not None
    )
    if not zenoh_given:
        given = [name for name in _TRACK_OPTIONS if getattr(args, name) is not None]
        given += [n for n in ("track_no_velocity", "track_no_covariance") if getattr(args, n)]
        if given:
            flags = ", ".join("--" + name.replace("_", "-") for name in given)
            raise ValueError(
                f"track options ({flags}) need a Zenoh session: add --zenoh-listen, "
                "--zenoh-connect, "
                "--zenoh-mode or --zenoh-config"
            )
        return None
    if args.zenoh_config is not None and not args.zenoh_config.is_file():
        raise ValueError(f"--zenoh-config {args.zenoh_config}: no such file")
    defaults = TrackPublishConfig()
    return TrackPublishConfig(
        zenoh=ZenohOptions(
            mode=args.zenoh_mode,
            listen_endpoints=tuple(args.zenoh_listen),
            connect_endpoints=tuple(args.zenoh_connect),
            multicast_scouting=None
            if args.zenoh_multicast is None
            else args.zenoh_multicast == "on",
            config_file=args.zenoh_config,
        ),
        rate_hz=defaults.rate_hz if args.track_rate_hz is None else args.track_rate_hz,
        key_prefix=args.track_prefix or defaults.key_prefix,
        source=args.track_source or defaults.source,
        faults=TrackFaults(
            delay_s=(args.track_delay_ms or 0.0) / 1000.0,
            drop_rate=args.track_drop or 0.0,
            pos_noise_std_m=args.track_noise_m or 0.0,
            omit_velocity=args.track_no_velocity,
            seed=args.seed,
        ),
        report_covariance=not args.track_no_covariance,
    )


def config_from_args(args: argparse.Namespace) -> MockConfig:
    """Turn parsed arguments into a `MockConfig` (raises ValueError/ConfigError on bad values)."""
    targets: tuple[tuple[str, int], ...] = (
        () if args.no_udp_target else tuple(args.udp_target or [("127.0.0.1", 14540)])
    )
    faults = FaultConfig(
        loss_rate=args.loss,
        latency_s=args.latency_ms / 1000.0,
        jitter_s=args.jitter_ms / 1000.0,
        duplicate_rate=args.duplicate,
        reorder_rate=args.reorder,
        corrupt_rate=args.corrupt,
        blackouts_s=tuple(args.blackout),
        direction=Direction(args.fault_direction),
        seed=args.seed,
    )
    home = args.home or (_CFG.home_lat_deg, _CFG.home_lon_deg, _CFG.home_alt_amsl_m)
    cfg = MockConfig(
        autopilot=args.autopilot,
        system_id=args.sysid,
        udp_listen=args.udp_listen,
        udp_targets=targets,
        tcp_listen=args.tcp_listen,
        physics_rate_hz=args.physics_hz,
        speed_factor=args.speed,
        home_lat_deg=home[0],
        home_lon_deg=home[1],
        home_alt_amsl_m=home[2],
        dynamics=_dynamics(args),
        stack=StackConfig(rc_present=not args.no_rc),
        params=dict(args.param),
        wind_ned_m_s=args.wind,
        wind_gust_std_m_s=args.gust_std,
        pos_noise_std_m=args.pos_noise,
        faults=faults,
        seed=args.seed,
        signing_key=read_signing_key(args.signing_key) if args.signing_key else None,
        report_path=args.report,
        prearm_failure=args.prearm_failure,
        tracks=tracks_from_args(args),
    )
    if args.scenario is not None:
        cfg = cfg.with_scenario(load_scenario(args.scenario))
    if args.scenario_clock != "boot":
        if args.scenario is None:
            raise ValueError(f"--scenario-clock {args.scenario_clock} needs --scenario")
        cfg = replace(
            cfg, scenario_clock=args.scenario_clock, world_epoch_utc_ns=args.world_epoch_utc_ns
        )
    elif args.world_epoch_utc_ns is not None:
        raise ValueError("--world-epoch-utc-ns needs --scenario-clock world")
    return cfg


def _status(vehicle: MockVehicle) -> str:
    t = vehicle.truth()
    return json.dumps(
        {
            "t_s": round(vehicle.now_s, 3),
            "mode": vehicle.mode_name,
            "armed": vehicle.armed,
            "pos_ned_m": [round(float(v), 3) for v in t.pos_ned_m],
            "vel_ned_m_s": [round(float(v), 3) for v in t.vel_ned_m_s],
        }
    )


def _operator_command(vehicle: MockVehicle, line: str, stop: asyncio.Event) -> str:
    words = line.split()
    if not words:
        return ""
    cmd, rest = words[0].lower(), words[1:]
    try:
        if cmd == "override":
            return f"mode {vehicle.pilot_override(rest[0] if rest else None)}"
        if cmd == "blackout":
            vehicle.blackout(float(rest[0]))
            return f"blackout {rest[0]} s"
        if cmd == "sticks":
            which = rest[0] if rest else "idle"
            sticks = {"idle": rc.idle_channels(), "centred": rc.centred_channels(), "none": None}
            if which not in sticks:
                raise ValueError("sticks idle | centred | none")
            vehicle.set_sticks(sticks[which])
            return f"sticks {which}"
        if cmd == "heartbeats":
            vehicle.suppress_heartbeats(float(rest[0]))
            return f"no heartbeats for {rest[0]} s"
        if cmd == "prearm":
            vehicle.set_prearm_failure(" ".join(rest) or None)
            return "prearm failure " + (" ".join(rest) or "cleared")
        if cmd == "status":
            return _status(vehicle)
        if cmd == "report":
            if rest:
                vehicle.write_report(Path(rest[0]))
                return f"report written to {rest[0]}"
            return json.dumps({k: v for k, v in vehicle.report().items() if k != "trajectory"})
        if cmd in ("quit", "exit"):
            stop.set()
            return "stopping"
    except (ValueError, IndexError) as exc:
        return f"error: {exc}"
    return (
        "commands: override [MODE] | sticks idle|centred|none | blackout S | heartbeats S | "
        "prearm [REASON] | status | report [PATH] | quit"
    )


def _start_stdin_reader(loop: asyncio.AbstractEventLoop, lines: asyncio.Queue[str | None]) -> None:
    """Read stdin on a daemon thread: a blocked readline must never hold up shutdown."""

    def reader() -> None:
        for line in sys.stdin:
            loop.call_soon_threadsafe(lines.put_nowait, line)
        loop.call_soon_threadsafe(lines.put_nowait, None)

    threading.Thread(target=reader, name="sitl_mock.stdin", daemon=True).start()


async def _operator(
    vehicle: MockVehicle, lines: asyncio.Queue[str | None], stop: asyncio.Event
) -> None:
    while (line := await lines.get()) is not None:
        reply = _operator_command(vehicle, line, stop)
        if reply:
            print(reply, flush=True)


async def run(cfg: MockConfig, duration_s: float | None, use_stdin: bool) -> None:
    """Run the vehicle until stopped (signal, ``quit``, or ``duration_s`` sim seconds)."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    async with MockVehicle(cfg) as vehicle:
        ready = {
            "ready": True,
            "autopilot": cfg.autopilot,
            "sysid": cfg.system_id,
            "udp_port": vehicle.udp_port,
            "tcp_port": vehicle.tcp_port,
            "udp_targets": [f"{h}:{p}" for h, p in cfg.udp_targets],
            "tracks": None
            if cfg.tracks is None
            else {
                "key_expr": f"{cfg.tracks.key_prefix}/@v1/obstacles/{cfg.tracks.source}/*",
                "listen": list(cfg.tracks.zenoh.listen_endpoints),
                "connect": list(cfg.tracks.zenoh.connect_endpoints),
                "rate_hz": cfg.tracks.rate_hz,
            },
        }
        print(json.dumps(ready), flush=True)
        tasks: list[asyncio.Task[None]] = []
        if use_stdin:
            lines: asyncio.Queue[str | None] = asyncio.Queue()
            _start_stdin_reader(loop, lines)
            tasks.append(
                asyncio.create_task(_operator(vehicle, lines, stop), name="sitl_mock.operator")
            )
        if duration_s is not None:
            tasks.append(
                asyncio.create_task(
                    _stop_after(vehicle, duration_s, stop), name="sitl_mock.duration"
                )
            )
        try:
            await stop.wait()
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await task


async def _stop_after(vehicle: MockVehicle, duration_s: float, stop: asyncio.Event) -> None:
    with contextlib.suppress(TimeoutError):
        await vehicle.wait_for(
            lambda v: v.now_s >= duration_s,
            timeout_s=duration_s / vehicle.config.speed_factor + 60.0,
        )
    stop.set()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sitl-mock``."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(run(cfg, args.duration, use_stdin=not args.no_stdin))
    except OSError as exc:
        print(f"sitl-mock: cannot open sockets or session: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # e.g. Zenoh rejects the --zenoh-config file
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
