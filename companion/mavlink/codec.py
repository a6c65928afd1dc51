"""Sans-I/O MAVLink codec: ``receive_data(bytes) -> events`` and ``encode_*(...) -> bytes``.

The codec owns one pymavlink ``MAVLink`` object (robust parsing on) but never touches a socket or
a clock: the transport feeds it bytes, the caller stamps the events. Wire units (degE7, mm,
milliseconds) are converted here and nowhere else. A message that fails to parse, or a pose with
a non-finite or physically impossible field, is counted in `DecodeStats` and dropped, so nothing
malformed (no NaN, no 1e38 m) reaches the estimator or the controller.

With `MavlinkCodec.setup_signing` every packet sent is signed and every packet received must
carry a valid signature of the same key, newer than the last one of its stream: unsigned,
wrongly signed and replayed packets are counted and dropped like any bad data.
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.mavlink.events import (
    MAV_AUTOPILOT_INVALID,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_FRAME_LOCAL_NED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_PARAM_TYPE_INT8,
    MAV_PARAM_TYPE_INT16,
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_UINT8,
    MAV_PARAM_TYPE_UINT16,
    MAV_PARAM_TYPE_UINT32,
    MAV_TYPE_ONBOARD_CONTROLLER,
    TYPE_MASK_POSITION_VELOCITY_YAW_RATE,
    TYPE_MASK_VELOCITY_YAW_RATE,
    Attitude,
    CommandAck,
    Event,
    ExtendedSysState,
    GlobalOrigin,
    Heartbeat,
    LocalPosition,
    ParamValue,
    StatusText,
    attitude_problem,
    position_problem,
)
from companion.types import FloatArray, VelocityCommand, vec3

__all__ = ["DecodeStats", "Event", "MavlinkCodec", "decode_param"]

# The integer's bytes as PX4 puts them in PARAM_VALUE's float (MAV_PROTOCOL_CAPABILITY_PARAM_
# ENCODE_BYTEWISE); ArduPilot casts the integer to float instead.
_BYTEWISE = {
    MAV_PARAM_TYPE_UINT8: "<B3x",
    MAV_PARAM_TYPE_INT8: "<b3x",
    MAV_PARAM_TYPE_UINT16: "<H2x",
    MAV_PARAM_TYPE_INT16: "<h2x",
    MAV_PARAM_TYPE_UINT32: "<I",
    MAV_PARAM_TYPE_INT32: "<i",
}


def decode_param(wire_value: float, param_type: int, bytewise: bool) -> float:
    """The number a PARAM_VALUE carries: bytewise integers (PX4) or C-cast ones (ArduPilot)."""
    fmt = _BYTEWISE.get(param_type)
    if not bytewise or fmt is None:
        return float(wire_value)
    return float(struct.unpack(fmt, struct.pack("<f", wire_value))[0])


@dataclass(slots=True)
class DecodeStats:
    """Counters of what the decoder saw (never reset; read them for logs and health).

    Attributes:
        messages: Well-formed messages parsed.
        events: Messages turned into events.
        bad_data: Byte runs that failed to parse (bad prefix, CRC, length, signature).
        rejected: Well-formed messages with an invalid value (non-finite pose, ...).
        ignored: Well-formed messages we do not use.
        bad_chunks: Received chunks (datagrams, stream reads) with at least one bad run.
        unsigned: Packets dropped for carrying no signature (signing on; part of bad_data).
        bad_signature: Packets whose signature is not of our key (part of bad_data).
        replayed: Validly signed packets not newer than their stream's last (part of bad_data).
        last_error: Reason of the last bad or rejected message.
    """

    messages: int = 0
    events: int = 0
    bad_data: int = 0
    rejected: int = 0
    ignored: int = 0
    bad_chunks: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    last_error: str = ""

    @property
    def dropped(self) -> int:
        """Bad plus rejected messages."""
        return self.bad_data + self.rejected


class _Sink:
    """A write-only 'file' that collects what pymavlink sends."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, data: bytes) -> None:
        self.buf.extend(data)

    def take(self) -> bytes:
        out = bytes(self.buf)
        self.buf.clear()
        return out


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


_SIGNATURE_REJECTED = "Invalid signature"
"""pymavlink's BAD_DATA reason for a packet refused by the signing check."""
_NEW_STREAM_WINDOW = 6000 * 1000
"""A stream seen for the first time may be this far behind our timestamp (1 min, as in C)."""


class _SigningMAVLink(mavlink2.MAVLink):  # type: ignore[misc]  # pymavlink is untyped here
    """pymavlink's parser, with the signature checked before the packet's timestamp is trusted.

    pymavlink 2.4's ``check_signature`` records a packet's timestamp as its stream's latest
    *before* comparing the signature: one forged packet with the vehicle's ids, a far-future
    timestamp and any signature would make every genuine packet of that stream a "replay"
    from then on. The MAVLink C library (``mavlink_signature_check``) compares the signature
    first; so does this.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.bad_signatures = 0
        self.replays = 0

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()
        if digest[:6] != bytes(msgbuf[-6:]):
            self.bad_signatures += 1
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if (last is not None and timestamp <= last) or (
            last is None and timestamp + _NEW_STREAM_WINDOW < signing.timestamp
        ):
            self.replays += 1
            return False
        signing.stream_timestamps[stream] = timestamp
        # We next sign with the larger of our timestamp and the newest one we accepted.
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


@dataclass(slots=True)
class MavlinkCodec:
    """Bytes <-> events and commands, for one MAVLink 2 endpoint.

    Attributes:
        system_id: Our system id (adopt the vehicle's with `set_system_id`).
        component_id: Our component id (191, onboard computer).
        stats: Decoder counters.
    """

    system_id: int = 1
    component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER
    stats: DecodeStats = field(default_factory=DecodeStats)
    _sink: _Sink = field(default_factory=_Sink)
    _mav: Any = None
    _signature_rejected: int = 0

    def __post_init__(self) -> None:
        self._mav = _SigningMAVLink(
            self._sink, srcSystem=self.system_id, srcComponent=self.component_id
        )
        self._mav.robust_parsing = True

    def set_system_id(self, system_id: int) -> None:
        """Send as ``system_id`` from now on (a companion shares its vehicle's system id)."""
        self.system_id = system_id
        self._mav.srcSystem = system_id

    # -- signing -------------------------------------------------------------------------------

    def setup_signing(self, key: bytes, timestamp: int, link_id: int = 0) -> None:
        """Sign every packet from now on and accept only packets signed with ``key``.

        Args:
            key: The 32-byte secret key.
            timestamp: The first signing timestamp (10 us ticks since 2015-01-01 UTC); it must
                be past every timestamp this companion signed with before.
            link_id: Our link id in the signature (0-255).
        """
        if len(key) != 32:
            raise ValueError("a MAVLink signing key has 32 bytes")
        if not 0 <= link_id <= 255 or not 0 <= timestamp < 1 << 48:
            raise ValueError("link_id must be 0-255 and timestamp within 48 bits")
        signing = self._mav.signing
        signing.secret_key = bytes(key)
        signing.link_id = link_id
        signing.timestamp = timestamp
        signing.sign_outgoing = True
        signing.allow_unsigned_callback = None  # nothing unsigned is accepted

    @property
    def signing(self) -> bool:
        """True once `setup_signing` was called."""
        return self._mav.signing.secret_key is not None

    @property
    def signing_timestamp(self) -> int:
        """The timestamp the next signed packet will carry (0 without signing)."""
        return int(self._mav.signing.timestamp) if self.signing else 0

    def advance_signing_timestamp(self, timestamp: int) -> None:
        """Never sign below ``timestamp`` from now on (it only moves forward)."""
        signing = self._mav.signing
        signing.timestamp = max(int(signing.timestamp), int(timestamp))

    # -- decoding ------------------------------------------------------------------------------

    def receive_data(self, data: bytes, *, datagram: bool = False) -> list[Event]:
        """Parse ``data`` and return the events it completes, in order.

        Args:
            data: Received bytes; on a stream (TCP, serial) any chunking.
            datagram: ``data`` is one whole datagram: a message it leaves unfinished is bad
                data, never completed by the next datagram (a corrupted length byte would
                otherwise swallow the next, good, datagram).
        """
        stats = self.stats
        bad_before = stats.bad_data
        try:
            msgs = self._mav.parse_buffer(data)
        except Exception as exc:
            stats.bad_data += 1
            stats.last_error = f"parser error: {exc}"
            self._reset_parser()
            msgs = None
        events: list[Event] = []
        if msgs:
            for msg in msgs:
                ev = self._convert(msg)
                if ev is not None:
                    events.append(ev)
        if datagram and self._mav.buf_len() > 0:
            stats.bad_data += 1
            stats.last_error = "datagram ends inside a message"
            self._reset_parser()
        if stats.bad_data != bad_before:
            stats.bad_chunks += 1
            if self._signature_rejected:
                # Every rejected packet is one BAD_DATA; the signed ones also failed the check.
                mav = self._mav
                stats.bad_signature = mav.bad_signatures
                stats.replayed = mav.replays
                stats.unsigned = self._signature_rejected - mav.bad_signatures - mav.replays
        return events

    def _reset_parser(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink2.HEADER_LEN_V1 + 2

    def _convert(self, msg: Any) -> Event | None:
        msg_type = msg.get_type()
        if msg_type == "BAD_DATA":
            reason = str(getattr(msg, "reason", "bad data"))
            self.stats.bad_data += 1
            self.stats.last_error = reason
            if reason == _SIGNATURE_REJECTED:
                self._signature_rejected += 1
            return None
        self.stats.messages += 1
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        ev: Event | None
        if msg_type == "LOCAL_POSITION_NED":
            pos, vel = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
            problem = position_problem(pos, vel)
            if problem is not None:
                self._reject(f"LOCAL_POSITION_NED with {problem}")
                return None
            ev = LocalPosition(sysid, compid, msg.time_boot_ms / 1000.0, vec3(*pos), vec3(*vel))
        elif msg_type == "ATTITUDE":
            roll, pitch, yaw, yaw_rate = msg.roll, msg.pitch, msg.yaw, msg.yawspeed
            problem = attitude_problem(roll, pitch, yaw, yaw_rate)
            if problem is not None:
                self._reject(f"ATTITUDE with {problem}")
                return None
            ev = Attitude(sysid, compid, msg.time_boot_ms / 1000.0, roll, pitch, yaw, yaw_rate)
        elif msg_type == "HEARTBEAT":
            ev = Heartbeat(
                sysid,
                compid,
                msg.type,
                msg.autopilot,
                msg.base_mode,
                msg.custom_mode,
                msg.system_status,
            )
        elif msg_type in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
            lat, lon, alt = msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                self._reject(f"{msg_type} outside the globe")
                return None
            ev = GlobalOrigin(sysid, compid, lat, lon, alt, msg_type == "HOME_POSITION")
        elif msg_type == "EXTENDED_SYS_STATE":
            ev = ExtendedSysState(sysid, compid, msg.landed_state)
        elif msg_type == "COMMAND_ACK":
            ev = CommandAck(
                sysid,
                compid,
                msg.command,
                msg.result,
                int(getattr(msg, "target_system", 0) or 0),
                int(getattr(msg, "target_component", 0) or 0),
            )
        elif msg_type == "PARAM_VALUE":
            name = msg.param_id
            if isinstance(name, bytes | bytearray):
                name = bytes(name).decode("ascii", "replace")
            ev = ParamValue(
                sysid, compid, str(name).rstrip("\x00"), float(msg.param_value), msg.param_type
            )
        elif msg_type == "STATUSTEXT":
            text = (
                msg.text
                if isinstance(msg.text, str)
                else bytes(msg.text).decode("utf-8", "replace")
            )
            ev = StatusText(sysid, compid, msg.severity, text)
        else:
            self.stats.ignored += 1
            return None
        self.stats.events += 1
        return ev

    def _reject(self, reason: str) -> None:
        self.stats.rejected += 1
        self.stats.last_error = reason

    # -- encoding ------------------------------------------------------------------------------

    def _pack(self, msg: Any) -> bytes:
        self._mav.send(msg)
        return self._sink.take()

    def encode_heartbeat(self, system_status: int) -> bytes:
        """HEARTBEAT of an onboard computer (type 18, autopilot invalid) with ``system_status``."""
        return self._pack(
            self._mav.heartbeat_encode(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, system_status
            )
        )

    def encode_velocity_setpoint(
        self,
        command: VelocityCommand,
        time_boot_s: float,
        target_system: int,
        target_component: int,
    ) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED with velocity and an explicit yaw rate (mask 0x05C7).

        Raises:
            ValueError: a field of ``command`` is not finite (never put NaN on the wire).
        """
        vn, ve, vd = (float(v) for v in command.vel_ned_m_s)
        yaw_rate = float(command.yaw_rate_rad_s)
        if not _finite(vn, ve, vd, yaw_rate):
            raise ValueError("refusing to encode a non-finite velocity command")
        time_boot_ms = int(time_boot_s * 1000.0) & 0xFFFFFFFF
        return self._pack(
            self._mav.set_position_target_local_ned_encode(
                time_boot_ms,
                target_system,
                target_component,
                MAV_FRAME_LOCAL_NED,
                TYPE_MASK_VELOCITY_YAW_RATE,
                0.0,
                0.0,
                0.0,
                vn,
                ve,
                vd,
                0.0,
                0.0,
                0.0,
                0.0,
                yaw_rate,
            )
        )

    def encode_position_velocity_setpoint(
        self,
        command: VelocityCommand,
        pos_ned_m: FloatArray,
        time_boot_s: float,
        target_system: int,
        target_component: int,
    ) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED: position, velocity feed-forward, yaw rate (0x05C0).

        Raises:
            ValueError: a field is not finite (never put NaN on the wire).
        """
        vn, ve, vd = (float(v) for v in command.vel_ned_m_s)
        pn, pe, pd = (float(v) for v in pos_ned_m)
        yaw_rate = float(command.yaw_rate_rad_s)
        if not _finite(vn, ve, vd, pn, pe, pd, yaw_rate):
            raise ValueError("refusing to encode a non-finite position/velocity command")
        time_boot_ms = int(time_boot_s * 1000.0) & 0xFFFFFFFF
        return self._pack(
            self._mav.set_position_target_local_ned_encode(
                time_boot_ms, target_system, target_component, MAV_FRAME_LOCAL_NED,
                TYPE_MASK_POSITION_VELOCITY_YAW_RATE, pn, pe, pd, vn, ve, vd, 0.0, 0.0, 0.0,
                0.0, yaw_rate,
            )
        )  # fmt: skip

    def encode_param_request_read(
        self, target_system: int, target_component: int, name: str
    ) -> bytes:
        """PARAM_REQUEST_READ of ``name`` (index -1: by name)."""
        if not 0 < len(name) <= 16:
            raise ValueError("a parameter name has 1 to 16 characters")
        return self._pack(
            self._mav.param_request_read_encode(
                target_system, target_component, name.encode("ascii"), -1
            )
        )

    def encode_command_long(
        self,
        target_system: int,
        target_component: int,
        command: int,
        params: tuple[float, ...] = (),
        confirmation: int = 0,
    ) -> bytes:
        """COMMAND_LONG ``command`` with up to seven params (missing ones are 0)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError("COMMAND_LONG takes at most 7 params")
        return self._pack(
            self._mav.command_long_encode(
                target_system, target_component, command, confirmation, *p
            )
        )

    def encode_set_message_interval(
        self, target_system: int, target_component: int, message_id: int, rate_hz: float
    ) -> bytes:
        """MAV_CMD_SET_MESSAGE_INTERVAL: stream ``message_id`` at ``rate_hz``."""
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        return self.encode_command_long(
            target_system, target_component, MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, interval_us)
        )

    def encode_request_message(
        self, target_system: int, target_component: int, message_id: int
    ) -> bytes:
        """MAV_CMD_REQUEST_MESSAGE: ask once for ``message_id``."""
        return self.encode_command_long(
            target_system, target_component, MAV_CMD_REQUEST_MESSAGE, (message_id,)
        )

    def encode_set_mode(
        self,
        target_system: int,
        target_component: int,
        custom_main_mode: int,
        custom_sub_mode: int = 0,
    ) -> bytes:
        """MAV_CMD_DO_SET_MODE with the custom-mode flag and the autopilot's mode numbers."""
        return self.encode_command_long(
            target_system,
            target_component,
            MAV_CMD_DO_SET_MODE,
            (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_main_mode, custom_sub_mode),
        )

    def encode_arm(self, target_system: int, target_component: int, arm: bool = True) -> bytes:
        """MAV_CMD_COMPONENT_ARM_DISARM."""
        return self.encode_command_long(
            target_system, target_component, MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,)
        )

    def encode_takeoff(self, target_system: int, target_component: int, height_m: float) -> bytes:
        """MAV_CMD_NAV_TAKEOFF to ``height_m`` above home (param 7)."""
        if not math.isfinite(height_m):
            raise ValueError("takeoff height must be finite")
        return self.encode_command_long(
            target_system,
            target_component,
            MAV_CMD_NAV_TAKEOFF,
            (0, 0, 0, math.nan, 0, 0, height_m),
        )
