#!/usr/bin/env python3
"""A robot-side implementation of the IPCR tether protocol, version 3.

Written from protocol/WIRE.md alone (standard library only).  Rule ids in the comments
(H1, Q2, C3, S1, F4, W4, O1, ...) name the WIRE.md rule each piece implements. H3, S2 and
R1-R5 are the station's rules; the robot relies on none of them beyond C1 and C5.

    python3 robot.py --tcp 127.0.0.1:0         # listen; prints "TCP 127.0.0.1:NNNN" first
    python3 robot.py --tcp 127.0.0.1:7000 --leak   # leak sensor wet from boot
    python3 robot.py --tcp 127.0.0.1:0 --telemetry-cap-hz 20   # clamps telemetry_rate_hz
    python3 robot.py --self-test               # the test vectors of WIRE.md section 8

While it runs, lines on standard input change the plant (F5 causes): `leak on|off`,
`undervoltage on|off` (the input reads 300 V, below its 320 V minimum), `overtemp on|off`
(the motor bay reads 95 °C, over its 85 °C limit), `motor on|off` (a motor fault),
`snag on|off` (the body is held: the wheels spin, and after 2 s `stall` latches).
On exit (SIGINT/SIGTERM, or `quit` on stdin) it prints its counters on stderr.
"""

import argparse
import collections
import fcntl
import math
import os
import re
import selectors
import signal
import socket
import struct
import sys
import time
import zlib

# --------------------------------------------------------------------------------------
# Constants (WIRE.md header, section 5 "Timers and limits")
# --------------------------------------------------------------------------------------

PROTOCOL_VERSION = 3
SCHEMA_FINGERPRINT = 0xB495C6CEBF8D80DF  # v3; H1: the robot sends its own, never an echo

FRAME_MAX_LEN = 512          # frame.max_len, delimiter included (section 1.4)
FRAME_MAX_DATA = FRAME_MAX_LEN - 1  # COBS bytes before the 0x00
ENVELOPE_MAX = 500           # frame.max_envelope
HEARTBEAT_PERIOD = 0.200     # robot.heartbeat_period (W1)
IN_PROGRESS_EVERY = 1.0      # C4: at most robot.in_progress_every (5 s); we send every 1 s
REMEMBERED_IDS = 1024        # C5: at least robot.remembered_ids (64)
TICK = 0.005                 # main loop period: well inside C3's 50 ms and W4's 100 ms
SIOCOUTQNSD = 0x894B         # Linux: bytes in a TCP socket's send queue not yet sent
TELEMETRY_OUTQ_MAX = 256     # O1: telemetry to the socket only with <= one frame (256 bytes)
                             # of its send queue unsent

# Failsafes bit set (section 6)
LINK_LOSS, EMERGENCY_STOP, LEAK, OVER_TEMPERATURE, MOTOR_FAULT, UNDERVOLTAGE, STALL = (
    1 << i for i in range(7))
FAILSAFE_NAMES = ["link_loss", "emergency_stop", "leak", "over_temperature",
                  "motor_fault", "undervoltage", "stall"]


def f32(x):
    """Round a Python float to the nearest binary32 (what goes on the wire)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


# --------------------------------------------------------------------------------------
# Section 3: postcard, driven by a schema written as data
# --------------------------------------------------------------------------------------
# Types: "u8" "bool" "u16" "u32" "u64" "f32", ("struct", fields), ("array", T, N),
# ("enum", variants).  fields = ((name, type), ...); variants = ((name, fields), ...).
# Values: a struct is a dict; an enum value is a tuple (variant_name, {fields}).

U8, BOOL, U16, U32, U64, F32 = "u8", "bool", "u16", "u32", "u64", "f32"


def Struct(*fields):
    return ("struct", fields)


def Array(t, n):
    return ("array", t, n)


def Enum(*variants):
    return ("enum", variants)


def Unit(*names):
    return Enum(*[(n, ()) for n in names])


def V(name, **fields):
    """An enum value."""
    return (name, fields)


FAILSAFES = U16      # a u16 bit set, varint on the wire
MICROS = U64
MODE = Unit("Idle", "Driving", "Stopping", "Failsafe")
SEVERITY = Unit("Info", "Warning", "Error", "Critical")
WHEEL_FRAME = Unit("Front", "Rear")
PRELOAD_TARGET = Enum(("CompressionM", (("value", F32),)),
                      ("NormalForceN", (("value", F32),)))
FIELD = Unit("velocity_m_s", "rpm", "pressure_pa", "compression_m", "normal_force_n",
             "value", "curvature_per_m", "centre_rad")

COMMAND = Enum(
    ("Drive", (("velocity_m_s", F32),)),
    ("Stop", ()),
    ("EmergencyStop", ()),
    ("ClearFailsafe", (("failsafes", FAILSAFES),)),
    ("SetPreload", (("frame", WHEEL_FRAME), ("target", PRELOAD_TARGET))),
    ("SetArm", (("rpm", F32),)),
    ("SetJet", (("on", BOOL), ("pressure_pa", F32))),
    ("GetParam", (("id", U16),)),
    ("SetParam", (("id", U16), ("value", F32))),
    ("SetBend", (("curvature_per_m", F32), ("centre_rad", F32))),
)

DOWNLINK = Enum(
    ("Hello", (("version", U16), ("schema", U64))),        # H4: variant 0, frozen layout
    ("Heartbeat", (("station_time", MICROS),)),
    ("Ping", (("id", U32), ("station_time", MICROS))),
    ("Command", (("id", U32), ("command", COMMAND))),
)

REJECT = Enum(
    ("OutOfRange", (("field", FIELD), ("value", F32), ("min", F32), ("max", F32))),
    ("FailsafeActive", (("failsafes", FAILSAFES),)),
    ("CausePersists", (("failsafes", FAILSAFES),)),
    ("UnknownParam", (("id", U16),)),
    ("ReadOnlyParam", (("id", U16),)),
    ("Unavailable", ()),
    ("Superseded", (("by", U32),)),
)
ACK_STATUS = Enum(("Accepted", ()), ("InProgress", ()), ("Done", ()),
                  ("Rejected", (("reason", REJECT),)))
EVENT_KIND = Enum(
    ("Boot", ()),
    ("FailsafeRaised", (("failsafes", FAILSAFES),)),
    ("FailsafeCleared", (("failsafes", FAILSAFES),)),
    ("ModeChanged", (("from", MODE), ("to", MODE))),
    ("DuplicateCommand", (("id", U32),)),
    ("NotHandshaken", ()),
)
WHEEL_TELEMETRY = Struct(("speed_m_s", F32), ("torque_nm", F32), ("compression_m", F32),
                         ("normal_force_n", F32))
TELEMETRY_FIELDS = (
    ("robot_time", MICROS), ("odometry_m", F32), ("speed_m_s", F32),
    ("wheels", Array(WHEEL_TELEMETRY, 6)), ("roll_rad", F32), ("pitch_rad", F32),
    ("arm_rpm", F32), ("jet_pressure_pa", F32), ("supply_voltage_v", F32),
    ("supply_power_w", F32), ("cabin_temp_c", Array(F32, 2)), ("leak", BOOL),
    ("mode", MODE), ("failsafes", FAILSAFES), ("slip", F32),
)
UPLINK = Enum(
    ("HelloAck", (("version", U16), ("schema", U64), ("accepted", BOOL))),  # H4
    ("Heartbeat", (("robot_time", MICROS), ("mode", MODE), ("failsafes", FAILSAFES))),
    ("Pong", (("id", U32), ("station_time", MICROS), ("robot_time", MICROS))),
    ("Ack", (("id", U32), ("status", ACK_STATUS))),
    ("Telemetry", TELEMETRY_FIELDS),
    ("Event", (("robot_time", MICROS), ("severity", SEVERITY), ("kind", EVENT_KIND))),
    ("Param", (("id", U16), ("value", F32), ("min", F32), ("max", F32), ("writable", BOOL))),
)
DOWN_ENVELOPE = Struct(("seq", U32), ("msg", DOWNLINK))
UP_ENVELOPE = Struct(("seq", U32), ("msg", UPLINK))

VARINT_LIMITS = {U16: (3, 0xFFFF), U32: (5, 0xFFFFFFFF), U64: (10, 0xFFFFFFFFFFFFFFFF)}


class DecodeError(Exception):
    pass


class F32Bits(float):
    """A received f32 with its four bytes kept: C6's OutOfRange carries the value received
    bit for bit (a NaN as it came; a signalling NaN would be quieted by a float round trip).
    Arithmetic on it gives plain floats."""
    __slots__ = ("raw",)

    def __new__(cls, raw):
        v = super().__new__(cls, struct.unpack("<f", raw)[0])
        v.raw = bytes(raw)
        return v


def encode(t, v, out):
    """Append the postcard encoding of value v of type t to bytearray out (section 3)."""
    if t == U8:
        out.append(v)
    elif t == BOOL:
        out.append(1 if v else 0)
    elif t in VARINT_LIMITS:                 # unsigned LEB128
        if not 0 <= v <= VARINT_LIMITS[t][1]:
            raise ValueError("%s out of range: %r" % (t, v))
        while True:
            b = v & 0x7F
            v >>= 7
            if v:
                out.append(b | 0x80)
            else:
                out.append(b)
                break
    elif t == F32:                           # IEEE 754 binary32, little-endian
        if isinstance(v, F32Bits):
            out += v.raw                     # C6: a value received goes back bit for bit
        else:
            out += struct.pack("<f", v)
    elif t[0] == "struct":
        for name, ft in t[1]:
            encode(ft, v[name], out)
    elif t[0] == "array":
        assert len(v) == t[2]
        for item in v:
            encode(t[1], item, out)
    elif t[0] == "enum":                     # variant index as varint u32, then fields
        name, fields = v
        for index, (vname, vfields) in enumerate(t[1]):
            if vname == name:
                encode(U32, index, out)
                for fname, ft in vfields:
                    encode(ft, fields[fname], out)
                return
        raise ValueError("no variant %r" % name)
    else:
        raise TypeError(t)


class Reader:
    def __init__(self, data):
        self.data, self.pos = data, 0

    def byte(self):
        if self.pos >= len(self.data):
            raise DecodeError("unexpected end")
        b = self.data[self.pos]
        self.pos += 1
        return b

    def take(self, n):
        if self.pos + n > len(self.data):
            raise DecodeError("unexpected end")
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b


def decode(t, r):
    if t == U8:
        return r.byte()
    if t == BOOL:
        b = r.byte()
        if b > 1:                           # section 3: anything else is an error
            raise DecodeError("bad bool %d" % b)
        return b == 1
    if t in VARINT_LIMITS:
        max_bytes, max_val = VARINT_LIMITS[t]
        v = shift = 0
        for _ in range(max_bytes):
            b = r.byte()
            v |= (b & 0x7F) << shift
            if not b & 0x80:
                if v > max_val:
                    raise DecodeError("%s overflow" % t)
                return v
            shift += 7
        raise DecodeError("%s varint too long" % t)
    if t == F32:
        return F32Bits(r.take(4))
    if t[0] == "struct":
        return {name: decode(ft, r) for name, ft in t[1]}
    if t[0] == "array":
        return [decode(t[1], r) for _ in range(t[2])]
    if t[0] == "enum":
        index = decode(U32, r)
        if index >= len(t[1]):
            raise DecodeError("bad variant index %d" % index)
        name, vfields = t[1][index]
        return (name, {fname: decode(ft, r) for fname, ft in vfields})
    raise TypeError(t)


# --------------------------------------------------------------------------------------
# Section 2: CRC-32/ISO-HDLC and COBS; section 1: frames
# --------------------------------------------------------------------------------------

def crc32(data):
    return zlib.crc32(data) & 0xFFFFFFFF     # zlib's CRC is CRC-32/ISO-HDLC


def cobs_encode(data):
    """Section 2, standard COBS. When the data ends right after a 255 block the encoder
    adds no trailing 01 block (the decoder accepts a frame with or without it)."""
    out = bytearray([0])
    code_idx, code = 0, 1
    after_full_block = False                 # the open block was started by a 255 block
    for b in data:
        after_full_block = False
        if b == 0:
            out[code_idx] = code
            code_idx, code = len(out), 1
            out.append(0)
        else:
            out.append(b)
            code += 1
            if code == 0xFF:                 # 254 data bytes, no implied zero
                out[code_idx] = code
                code_idx, code = len(out), 1
                out.append(0)
                after_full_block = True
    if after_full_block and len(data) > 0:
        del out[code_idx]                    # no trailing 01 block after a final 255 block
    else:
        out[code_idx] = code
    return bytes(out)


def cobs_decode(data):
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise DecodeError("zero in COBS data")
        end = i + code
        if end > n:
            raise DecodeError("COBS block runs past the frame")
        out += data[i + 1:end]
        i = end
        if code < 0xFF and i < n:            # implied zero, except at the very end
            out.append(0)
    return bytes(out)


def encode_frame(envelope_type, seq, msg):
    """Section 1: cobs(body || crc32_le(body)) || 0x00."""
    body = bytearray()
    encode(envelope_type, {"seq": seq, "msg": msg}, body)
    if len(body) > ENVELOPE_MAX:
        raise ValueError("envelope of %d bytes" % len(body))
    frame = cobs_encode(bytes(body) + struct.pack("<I", crc32(body))) + b"\x00"
    assert len(frame) <= FRAME_MAX_LEN
    return frame


class FrameError(Exception):
    def __init__(self, kind, detail=""):
        super().__init__("%s %s" % (kind, detail))
        self.kind = kind


def decode_frame(envelope_type, data):
    """Decode the COBS bytes of one frame (without its 0x00). Raises FrameError(kind)."""
    try:
        raw = cobs_decode(data)
    except DecodeError as e:
        raise FrameError("framing", str(e))
    if len(raw) < 6:                         # section 1: at least 6 bytes
        raise FrameError("framing", "short frame")
    body, crc = raw[:-4], struct.unpack("<I", raw[-4:])[0]
    if crc32(body) != crc:
        raise FrameError("crc")
    r = Reader(body)
    try:
        env = decode(envelope_type, r)
    except DecodeError as e:
        raise FrameError("decode", str(e))
    if r.pos != len(body):                   # must consume every byte
        raise FrameError("decode", "trailing bytes")
    return env


class Deframer:
    """Section 1: split at 0x00, skip empty frames, never buffer more than 512 bytes."""

    def __init__(self, stats):
        self.buf = bytearray()
        self.discarding = False
        self.stats = stats

    def feed(self, data):
        frames = []
        for b in data:
            if self.discarding:              # after an oversize frame: up to the next 0x00
                if b == 0:
                    self.discarding = False
                continue
            if b == 0:
                if self.buf:                 # empty frames are skipped
                    frames.append(bytes(self.buf))
                    self.buf.clear()
                continue
            if len(self.buf) >= FRAME_MAX_DATA:   # a 512th byte that is not 0x00
                self.stats["rx_oversize"] += 1
                self.buf.clear()
                self.discarding = True
                continue
            self.buf.append(b)
        return frames


# --------------------------------------------------------------------------------------
# Parameters (section 6 table; P1-P3)
# --------------------------------------------------------------------------------------

class Param:
    def __init__(self, pid, name, default, lo, hi, writable):
        self.id, self.name, self.writable = pid, name, writable
        self.value, self.min, self.max = f32(default), f32(lo), f32(hi)

    def message(self):
        """P1/P2/C5: the value now (as applied) and the robot's own limits."""
        return V("Param", id=self.id, value=self.value, min=self.min, max=self.max,
                 writable=self.writable)


MAX_SPEED = 5.0 / 60.0   # 5 m/min: f32 0x3daaaaab = 0.083333336 (section 6, Drive)
PARAM_TABLE = [          # section 6, "Parameters": id, name, default, min, max, writable
    (0, "link_timeout_s", 1.5, 0.2, 30, True),
    (1, "telemetry_rate_hz", 50, 1, 100, True),
    (2, "max_speed_m_s", MAX_SPEED, MAX_SPEED, MAX_SPEED, False),
    (3, "max_accel_m_s2", 0.05, 0.005, 0.2, True),
    (4, "max_jet_pressure_pa", 2e7, 2e7, 2e7, False),
    (5, "wheel_mu", 0.5, 0.05, 1, True),
]
P_LINK_TIMEOUT, P_TELEMETRY_RATE, P_MAX_SPEED, P_MAX_ACCEL, P_MAX_JET, P_WHEEL_MU = range(6)


def make_params(telemetry_cap_hz=None):
    """The robot's parameters. With a telemetry cap (--telemetry-cap-hz) the limits stay
    1-100 Hz but the rate applied is at most the cap, from boot on (P2 allows clamping)."""
    params = [Param(*row) for row in PARAM_TABLE]
    if telemetry_cap_hz is not None:
        p = params[P_TELEMETRY_RATE]
        p.value = f32(min(p.value, telemetry_cap_hz))
    return params


# Command limits (section 6, "limits (firmware defaults)")
PRELOAD_COMPRESSION_MAX = f32(0.060)
PRELOAD_FORCE_MAX = f32(5000.0)
ARM_RPM_MIN, ARM_RPM_MAX = f32(10.0), f32(30.0)
BEND_CURVATURE_MAX = f32(0.5)           # radius >= 2.0 m
TWO_PI = f32(2 * math.pi)

# --------------------------------------------------------------------------------------
# Plant constants (plausible numbers from MODEL.md)
# --------------------------------------------------------------------------------------
MASS_KG = 450.0
WHEEL_RADIUS_M = 0.150
PIPE_DIAMETER_M = 1.4
COMPRESSION0_M = 0.031219                # Δx that gives 2288.4 N per wheel at d = 1.4 m
SPRING_N_PER_M = 2288.40 / 0.031219
RESISTANCE_N = 1500.0                    # rolling, tether drag, brushes (while moving)
PRELOAD_RATE_M_S = 0.002                 # linkage actuator speed
ARM_RATE_RPM_S = 10.0
JET_RATE_PA_S = 5e6
SUPPLY_V = 380.0                         # the input with the tether healthy
# F5: the robot's own limits (not on the wire)
UNDERVOLTAGE_MIN_V = 320.0               # MODEL.md's default minimum input
SAGGED_SUPPLY_V = 300.0                  # what `undervoltage on` makes the input read
CABIN_TEMP_C = (31.5, 38.0)              # electronics, motor bay
CABIN_TEMP_LIMIT_C = 85.0
HOT_MOTOR_BAY_C = 95.0                   # what `overtemp on` makes the motor bay read
STALL_AFTER_S = 2.0                      # F5: wheels turning without motion for 2 s
CAUSE_LATCH_S = 0.2                      # F5: each within 1 s of its cause; we take 0.2 s
# F2: a failsafe decelerates "as hard as the drive allows, at least max_accel_m_s2"
DRIVE_MAX_DECEL_M_S2 = 0.2
STANDING_SPEED_M_S = 0.001               # C3: below this the body stands (speed_m_s 0)


def log(*a):
    if VERBOSE:
        print("[robot %.3f]" % time.monotonic(), *a, file=sys.stderr, flush=True)


VERBOSE = False


# --------------------------------------------------------------------------------------
# One TCP connection = one link (5.1); its own sequence numbers (Q1, Q2) and queues (O1)
# --------------------------------------------------------------------------------------

class Link:
    def __init__(self, sock, stats):
        self.sock = sock
        self.stats = stats
        self.deframer = Deframer(stats)
        self.tx_seq = 0                      # Q1: from 0 at the start of each connection
        self.rx_expected = None              # Q2: first frame is in order, whatever its seq
        self.answers = collections.deque()   # O1: answers ...
        self.telemetry = collections.deque()  # ... go before any telemetry waiting
        self.current = b""                   # a frame on the line is finished, never cut
        self.first_non_hello_seen = False    # H2: NotHandshaken answers only the first
        self.closed = False

    def note_rx_seq(self, seq):
        """Q2: statistics only; a frame is never dropped for its seq."""
        if self.rx_expected is not None:
            n = (seq - self.rx_expected) % (1 << 32)
            if 0 < n < (1 << 31):
                self.stats["rx_lost"] += n
            elif n >= (1 << 31):
                self.stats["rx_seq_resets"] += 1
        self.rx_expected = (seq + 1) % (1 << 32)

    def send_answer(self, msg):
        self.answers.append(msg)

    def drop_waiting_telemetry(self):
        """H2/H5: telemetry of an ended session is never sent after it."""
        self.stats["tx_telemetry_dropped"] += len(self.telemetry)
        self.telemetry.clear()

    def send_telemetry(self, msg):
        # O1: a robot that cannot keep up drops telemetry, never answers. Keep only the
        # newest waiting telemetry frame.
        if self.telemetry:
            self.stats["tx_telemetry_dropped"] += len(self.telemetry)
            self.telemetry.clear()
        self.telemetry.append(msg)

    def pending(self):
        """Wait for the socket to be writable only with part of a frame still to send; the
        queues themselves are flushed on every tick of the main loop."""
        return bool(self.current)

    def kernel_queue(self):
        """O1 over TCP: bytes waiting in the kernel's send queue cannot be overtaken, so
        telemetry is handed over only when nothing (or almost nothing) waits there unsent;
        answers always are. Elsewhere than Linux this reads 0 (no gating)."""
        try:
            return struct.unpack("i", fcntl.ioctl(self.sock.fileno(), SIOCOUTQNSD,
                                                  b"\0\0\0\0"))[0]
        except OSError:
            return 0

    def flush(self):
        while not self.closed:
            if not self.current:
                if self.answers:
                    msg = self.answers.popleft()
                elif self.telemetry and self.kernel_queue() <= TELEMETRY_OUTQ_MAX:
                    msg = self.telemetry.popleft()
                else:
                    return
                # The seq is given when the frame goes on the line, so that seqs on the
                # wire increase by one even though answers overtake telemetry (Q1).
                self.current = memoryview(encode_frame(UP_ENVELOPE, self.tx_seq, msg))
                self.tx_seq = (self.tx_seq + 1) & 0xFFFFFFFF
                self.stats["tx_frames"] += 1
            try:
                n = self.sock.send(self.current)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.closed = True
                return
            self.current = self.current[n:]


class Session:
    """What an accepted Hello starts (H5): seen ids (C5) and the latest stop id (S1)."""
    counter = 0

    def __init__(self):
        Session.counter += 1
        self.number = Session.counter
        self.seen = collections.OrderedDict()   # id -> Seen
        self.stop_id = None                     # S1: highest Stop/EmergencyStop id
        self.slot_latest = {}                   # S3: slot -> id of its latest executed


class Seen:
    def __init__(self, name, param_id=None):
        self.name = name            # the command's variant
        self.param_id = param_id    # GetParam/SetParam: which Param to repeat (C5, P3)
        self.ack = None             # latest AckStatus sent


def slot_of(cmd):
    """S3: the slot a command sets; None for EmergencyStop, ClearFailsafe and GetParam."""
    name, f = cmd
    if name in ("Drive", "Stop"):
        return "drive"
    if name == "SetArm":
        return "arm"
    if name == "SetJet":
        return "jet"
    if name == "SetPreload":
        return ("preload", f["frame"][0])    # one slot per WheelFrame
    if name == "SetBend":
        return "bend"
    if name == "SetParam":
        return ("param", f["id"])            # one slot per parameter id
    return None


def is_motion(cmd):
    """S1: Drive at any speed, SetArm with rpm != 0, SetJet with on = true."""
    name, f = cmd
    return (name == "Drive" or (name == "SetArm" and f["rpm"] != 0)
            or (name == "SetJet" and f["on"]))


# SetBend (section 6): wheel 1 at roll, wheel 2 at roll - 2π/3, wheel 3 at roll + 2π/3;
# wheels 4-6 of the rear frame at the same angles. Angles clockwise from the top of the
# pipe, looking toward increasing chainage.
WHEEL_OFFSETS = (0.0, -2 * math.pi / 3, 2 * math.pi / 3)


def wheel_speed_ratio(i, roll, curvature, centre, diameter):
    """SetBend: wheel i (0-based) runs at v·R_i/R, R_i = R - (d/2)·cos(φ_i - ψ_b), i.e.
    1 - (d/2)·κ·cos(φ_i - ψ_b); exactly 1 on a straight (κ = 0)."""
    phi = roll + WHEEL_OFFSETS[i % 3]
    return 1.0 - (diameter / 2) * curvature * math.cos(phi - centre)


def bits_str(bits):
    return "|".join(n for i, n in enumerate(FAILSAFE_NAMES) if bits & (1 << i)) or "0"


# --------------------------------------------------------------------------------------
# The robot: firmware behaviour and a simple plant
# --------------------------------------------------------------------------------------

class Robot:
    def __init__(self, leak=False, telemetry_cap_hz=None):
        self.t0 = time.monotonic()
        self.stats = collections.Counter()
        # P4: parameters live in Robot, so they persist across connections and sessions
        # and return to their defaults only at power-up; ids 0-5 as in section 6's table.
        self.params = make_params(telemetry_cap_hz)
        self.telemetry_cap_hz = telemetry_cap_hz
        self.link = None
        self.session = None          # None: un-handshaken (H2)
        self.boot_reported = False   # section 6: Boot once per power-up
        # Watchdog (W2-W4)
        self.watchdog_armed = False
        self.last_feed = 0.0
        # Failsafes (F1-F7) and the plant conditions behind their causes (F4, F5)
        self.failsafes = 0
        self.raised_this_cycle = 0   # F2: bits latched in this control cycle, not reported
        self.leak_wet = leak         # the leak sensor
        self.supply_sagged = False   # `undervoltage on`: the input reads SAGGED_SUPPLY_V
        self.motor_bay_hot = False   # `overtemp on`: the motor bay reads HOT_MOTOR_BAY_C
        self.motor_fault = False     # `motor on`
        self.snagged = False         # `snag on`: the body is held, the wheels can spin
        self.cause_since = {}        # bit -> when its cause appeared (F5)
        self.spinning_since = None   # F5 stall: wheels turning without motion since
        # Plant
        self.drive_speed = 0.0       # the wheels' speed (the drive), m/s
        self.speed = 0.0             # body speed, m/s (the drive's, unless snagged)
        self.target = 0.0            # drive target, m/s
        self.odometry = 0.0
        self.brake = True
        self.arm_target = 0.0
        self.arm_rpm = 0.0
        self.jet_on = False
        self.jet_setpoint = 0.0
        self.jet_pa = 0.0
        self.preload_target = [COMPRESSION0_M, COMPRESSION0_M]   # front, rear compression
        self.compression = [COMPRESSION0_M, COMPRESSION0_M]
        # SetBend (section 6): a straight (κ = 0) at power-up; the last SetBend is kept
        # across sessions (it lives in Robot, not Session). Curvature 1/m, centre in [0, 2π).
        self.bend = (0.0, 0.0)
        # Section 6: roll is wheel 1's angle from the top, clockwise looking toward
        # increasing chainage (0: wheel 1 at the top); pitch + when forward is uphill. The
        # simulated pipe is level and the robot upright.
        self.roll = 0.0
        self.pitch = 0.0
        self.accel = 0.0
        self.mode = "Idle"
        # C3: Stops answered Accepted, not yet final: [(id, Session, Seen, last ack time)]
        self.pending_stops = []
        self.last_tick = time.monotonic()
        self.next_heartbeat = 0.0
        self.next_telemetry = 0.0

    # --- time and state -------------------------------------------------------------------
    def micros(self, now=None):
        return int(((now if now is not None else time.monotonic()) - self.t0) * 1e6)

    def param(self, pid):
        return self.params[pid].value

    def measured_speed(self):
        """C3: a body speed below 0.001 m/s is reported as speed_m_s 0."""
        return 0.0 if abs(self.speed) < STANDING_SPEED_M_S else self.speed

    def standing(self):
        """C3: standing is a measured body speed below 0.001 m/s, drive target zero and the
        brake on; anything else (moving, a target set, the brake still off) is not."""
        return self.measured_speed() == 0 and self.target == 0 and self.brake

    def supply_voltage(self):
        return SAGGED_SUPPLY_V if self.supply_sagged else SUPPLY_V

    def cabin_temps(self):
        return [CABIN_TEMP_C[0], HOT_MOTOR_BAY_C if self.motor_bay_hot else CABIN_TEMP_C[1]]

    def causes(self):
        """F4/F5: the failsafe bits whose cause is present now. link_loss, emergency_stop
        and stall have no persisting cause (F4); stall is latched by its own detector."""
        bits = 0
        if self.leak_wet:
            bits |= LEAK
        if self.supply_voltage() < UNDERVOLTAGE_MIN_V:
            bits |= UNDERVOLTAGE
        if max(self.cabin_temps()) > CABIN_TEMP_LIMIT_C:
            bits |= OVER_TEMPERATURE
        if self.motor_fault:
            bits |= MOTOR_FAULT
        return bits

    # --- sending ----------------------------------------------------------------------
    def answer(self, msg):
        if self.link and not self.link.closed:
            self.link.send_answer(msg)

    def ack(self, cid, status, seen=None):
        """C2: a command's acks are Done, or Rejected, or Accepted, InProgress..., then Done
        or Rejected: execute() sends one final ack or an Accepted, and only the pending-Stop
        bookkeeping (tick, overtake_stops) sends the rest."""
        if seen is not None:
            seen.ack = status        # C5: the latest ack, repeated for a duplicate
        self.answer(V("Ack", id=cid, status=status))
        self.stats["tx_ack_" + status[0]] += 1

    def event(self, severity, kind):
        # H2: events belong to a session. One that arises with none is not sent later;
        # the next session reads the failsafes in the heartbeat and telemetry.
        if self.session is not None:
            self.answer(V("Event", robot_time=self.micros(), severity=(severity, {}),
                          kind=kind))

    # --- links (5.1) ------------------------------------------------------------------
    def new_link(self, link):
        """A new connection replaces the old one and is a new, un-handshaken link."""
        self.drop_link()
        self.link = link
        self.session = None

    def drop_link(self):
        if self.link:
            try:
                self.link.sock.close()
            except OSError:
                pass
        self.end_session()
        self.link = None

    def end_session(self):
        # H5: a Stop still braking goes on physically; its acks belong to the ended
        # session and are never sent in a new one. H2: nor is its telemetry.
        self.session = None
        self.pending_stops = []
        if self.link:
            self.link.drop_waiting_telemetry()

    # --- receiving ----------------------------------------------------------------------
    def on_bytes(self, data):
        for raw in self.link.deframer.feed(data):
            try:
                env = decode_frame(DOWN_ENVELOPE, raw)
            except FrameError as e:          # section 1: counted by kind, never acted on
                self.stats["rx_" + e.kind] += 1
                log("dropped frame:", e)
                continue
            self.stats["rx_frames"] += 1
            self.link.note_rx_seq(env["seq"])   # Q2: statistics only
            self.on_message(env["msg"])

    def on_message(self, msg):
        name, f = msg
        now = time.monotonic()
        if name == "Hello":
            self.on_hello(f, now)
            return
        first_non_hello = not self.link.first_non_hello_seen
        self.link.first_non_hello_seen = True
        if self.session is None:
            # H2: act on nothing before an accepted handshake (no Ack, Pong, Param, no
            # effect; a Heartbeat does not feed the watchdog). MAY send NotHandshaken, at
            # most once per connection, in answer to its first frame that is not a Hello.
            self.stats["rx_before_handshake"] += 1
            if first_non_hello:
                self.link.send_answer(V("Event", robot_time=self.micros(),
                                        severity=("Warning", {}), kind=V("NotHandshaken")))
            return
        if name == "Heartbeat":
            self.last_feed = now             # W2: only station heartbeats feed it
        elif name == "Ping":
            # W5: at once, same id and station_time; robot_time taken when the Ping is
            # handled (W6: monotonic µs since power-up, as in every message)
            self.answer(V("Pong", id=f["id"], station_time=f["station_time"],
                          robot_time=self.micros(now)))
        elif name == "Command":
            self.on_command(f["id"], f["command"])

    def on_hello(self, f, now):
        accepted = f["version"] == PROTOCOL_VERSION and f["schema"] == SCHEMA_FINGERPRINT
        if not accepted:
            # H2: a refused Hello ends any session (again un-handshaken); W3: it neither
            # arms nor feeds the watchdog.
            self.end_session()
        # H1: our own version and fingerprint, never an echo of the station's
        self.link.send_answer(V("HelloAck", version=PROTOCOL_VERSION,
                                schema=SCHEMA_FINGERPRINT, accepted=accepted))
        log("Hello v%d %016x -> accepted=%s" % (f["version"], f["schema"], accepted))
        if not accepted:
            self.stats["hello_refused"] += 1
            return
        # H5: an accepted Hello (re)starts the session: ids and the stop id are forgotten,
        # the watchdog timer restarts; physical state and failsafes are kept. Q1: the
        # connection's seq goes on counting.
        self.end_session()
        self.session = Session()
        self.watchdog_armed = True           # W3: armed by the first accepted Hello
        self.last_feed = now                 # W2/W3: an accepted Hello feeds it
        self.next_heartbeat = now            # W1: heartbeats from the handshake on
        self.next_telemetry = now
        self.stats["sessions"] += 1
        if not self.boot_reported:           # section 6: once per power-up, right after
            self.boot_reported = True        # the first accepted HelloAck
            self.event("Info", V("Boot"))

    # --- commands (5.3-5.7) -------------------------------------------------------------
    def on_command(self, cid, cmd):
        s = self.session
        name, f = cmd
        if cid in s.seen:
            # C5: a duplicate (a resend, or an R3 status query) is not executed again;
            # P3: a Get/SetParam whose latest ack is Done repeats its Param (the value
            # now) first; then the latest ack; and a DuplicateCommand event.
            seen = s.seen[cid]
            s.seen.move_to_end(cid)
            self.stats["duplicates"] += 1
            if seen.param_id is not None and seen.ack == ("Done", {}):
                self.answer(self.params[seen.param_id].message())
            if seen.ack is not None:
                self.answer(V("Ack", id=cid, status=seen.ack))
                if seen.ack[0] in ("Accepted", "InProgress"):
                    # C4: the next InProgress is due within robot.in_progress_every of
                    # this repeat too; we keep our own 1 s cadence, counted from it.
                    self.pending_stops = [
                        (sid, sess, sn, time.monotonic() if sn is seen else last)
                        for sid, sess, sn, last in self.pending_stops]
            self.event("Info", V("DuplicateCommand", id=cid))
            return

        # C1: ids strictly increase within a session; the robot relies on that only to
        # compare a motion command's id with the latest stop id (S1).
        seen = Seen(name, f.get("id") if name in ("GetParam", "SetParam") else None)
        s.seen[cid] = seen
        while len(s.seen) > REMEMBERED_IDS:  # C5: at least robot.remembered_ids
            s.seen.popitem(last=False)

        reason = self.refusal(cid, cmd)      # S1, S3, then C6 (5.4)
        if reason is not None:
            self.stats["rejected"] += 1
            log("cmd %d %s %r -> Rejected %r" % (cid, name, f, reason))
            self.ack(cid, V("Rejected", reason=reason), seen)   # nothing executed
            return
        self.stats["executed"] += 1
        log("cmd %d %s %r" % (cid, name, f))
        slot = slot_of(cmd)
        if slot is not None:                 # S3: the latest executed command of its slot
            s.slot_latest[slot] = max(cid, s.slot_latest.get(slot, cid))
        self.execute(cid, cmd, seen)

    def refusal(self, cid, cmd):
        """The order of checks (5.4): a duplicate (C5, on_command), then S1, then S3, then
        C6's refusals: UnknownParam, ReadOnlyParam, OutOfRange (the first field out of
        range, in field order), FailsafeActive, Unavailable (never sent: nothing here is
        unavailable). ClearFailsafe, which has none of these, can be CausePersists (F4)."""
        name, f = cmd
        s = self.session
        motion = is_motion(cmd)
        # S1: an unseen motion command older than the session's latest stop; `by` is the
        # highest stop id of the session
        if motion and s.stop_id is not None and cid < s.stop_id:
            return V("Superseded", by=s.stop_id)
        # S3: an unseen command older than the latest executed command of its slot is
        # stale; a Stop or EmergencyStop never is (EmergencyStop has no slot)
        slot = slot_of(cmd)
        if slot is not None and name != "Stop":
            latest = s.slot_latest.get(slot)
            if latest is not None and cid < latest:
                return V("Superseded", by=latest)
        # P1, P2
        if name in ("GetParam", "SetParam"):
            if f["id"] >= len(self.params):
                return V("UnknownParam", id=f["id"])
            if name == "SetParam" and not self.params[f["id"]].writable:
                return V("ReadOnlyParam", id=f["id"])
        oor = self.out_of_range(cmd)
        if oor is not None:
            return oor
        # F1: motion is refused while any failsafe is latched, naming every latched bit
        if motion and self.failsafes:
            return V("FailsafeActive", failsafes=self.failsafes)
        # F4: if the cause of any named and latched bit persists, nothing is cleared
        if name == "ClearFailsafe":
            persisting = f["failsafes"] & self.failsafes & self.causes()
            if persisting:
                return V("CausePersists", failsafes=persisting)
        return None

    def out_of_range(self, cmd):
        """Section 6 limits. Any non-finite f32 a command's check reads is out of range."""
        name, f = cmd

        def check(field, value, lo, hi):
            if not math.isfinite(value) or not lo <= value <= hi:
                return V("OutOfRange", field=(field, {}), value=value, min=lo, max=hi)
            return None

        if name == "Drive":
            # |v| <= f32 0x3daaaaab; both sides are exact f32 values, so the comparison in
            # Python's doubles is the comparison in f32.
            vmax = self.param(P_MAX_SPEED)
            return check("velocity_m_s", f["velocity_m_s"], -vmax, vmax)
        if name == "SetPreload":
            tname, tv = f["target"]
            if tname == "CompressionM":
                return check("compression_m", tv["value"], 0.0, PRELOAD_COMPRESSION_MAX)
            return check("normal_force_n", tv["value"], 0.0, PRELOAD_FORCE_MAX)
        if name == "SetArm":
            if f["rpm"] == 0:
                return None
            # "0, or 10-30": an OutOfRange names min 10, max 30
            return check("rpm", f["rpm"], ARM_RPM_MIN, ARM_RPM_MAX)
        if name == "SetJet":
            if not f["on"]:
                return None                  # with on = false the pressure is not read
            return check("pressure_pa", f["pressure_pa"], 0.0, self.param(P_MAX_JET))
        if name == "SetParam":
            p = self.params[f["id"]]
            return check("value", f["value"], p.min, p.max)   # P2: the robot's own limits
        if name == "SetBend":
            r = check("curvature_per_m", f["curvature_per_m"], 0.0, BEND_CURVATURE_MAX)
            if r is not None:
                return r
            if not math.isfinite(f["centre_rad"]):   # its only way out of range
                return V("OutOfRange", field=("centre_rad", {}), value=f["centre_rad"],
                         min=0.0, max=TWO_PI)
        return None

    def execute(self, cid, cmd, seen):
        """Carry out a command refusal() let through. C8: the events it causes
        (ModeChanged, FailsafeRaised, FailsafeCleared) may go before or after its ack."""
        name, f = cmd
        s = self.session
        done = V("Done")
        if name == "Drive":
            # C7: a Stop still braking is overtaken by this Drive (any speed): it ends
            # Rejected(Superseded { by }) before the Drive's Done.
            self.overtake_stops(cid)
            self.target = f["velocity_m_s"]
            if self.target != 0:
                self.brake = False
            self.ack(cid, done, seen)        # C3: Done = target set; ramp not waited for
        elif name == "Stop":
            s.stop_id = cid if s.stop_id is None else max(s.stop_id, cid)   # S1
            # C3: not standing (moving, a target set, or the brake still off: wheels
            # spinning down with the body held) is Accepted, then Done at the stand. The
            # Stop decelerates at max_accel_m_s2 (step_plant).
            standing = self.standing()
            self.target = 0.0                # the arm and the jet keep running (C7)
            if not standing:
                # Accepted at once, Done when standing (tick), InProgress meanwhile (C4).
                # A second Stop while braking does not overtake the first: both end Done.
                self.ack(cid, V("Accepted"), seen)
                self.pending_stops.append((cid, s, seen, time.monotonic()))
            else:
                self.ack(cid, done, seen)    # standing: Done at once
        elif name == "EmergencyStop":
            s.stop_id = cid if s.stop_id is None else max(s.stop_id, cid)   # S1
            self.latch(EMERGENCY_STOP)       # F3: the latch is set, then Done at once
            self.ack(cid, done, seen)
        elif name == "ClearFailsafe":
            # F4: clear the named bits that are latched (the rest are ignored); F7: name
            # them in FailsafeCleared, no event if none was latched. F6: resumes nothing.
            # W2: this does not feed the watchdog, so without heartbeats link_loss
            # latches again at once.
            cleared = f["failsafes"] & self.failsafes
            self.failsafes &= ~cleared
            if STALL & cleared:
                self.spinning_since = None   # clearing a stall allows a new try
            self.ack(cid, done, seen)
            if cleared:
                log("failsafe cleared:", bits_str(cleared))
                self.event("Info", V("FailsafeCleared", failsafes=cleared))
        elif name == "SetPreload":
            # C3: MAY answer Done at once; telemetry shows the springs moving
            tname, tv = f["target"]
            c = tv["value"] if tname == "CompressionM" else tv["value"] / SPRING_N_PER_M
            self.preload_target[0 if f["frame"][0] == "Front" else 1] = min(
                c, PRELOAD_COMPRESSION_MAX)
            self.ack(cid, done, seen)
        elif name == "SetArm":
            self.arm_target = f["rpm"]
            self.ack(cid, done, seen)
        elif name == "SetJet":
            self.jet_on = f["on"]
            self.jet_setpoint = f["pressure_pa"] if f["on"] else 0.0
            self.ack(cid, done, seen)
        elif name == "GetParam":
            self.answer(self.params[f["id"]].message())   # P1: Param, then Done
            self.ack(cid, done, seen)
        elif name == "SetParam":
            p = self.params[f["id"]]
            value = f32(f["value"])
            if p.id == P_TELEMETRY_RATE and self.telemetry_cap_hz is not None:
                value = f32(min(value, self.telemetry_cap_hz))   # P2: MAY apply less
            p.value = value
            if p.id == P_TELEMETRY_RATE:
                self.next_telemetry = time.monotonic()
            self.answer(p.message())         # P2: the value as applied, then Done
            self.ack(cid, done, seen)
        elif name == "SetBend":
            # Moves nothing; accepted in every mode, during a failsafe too (F1). The
            # centre is taken mod 2π.
            self.bend = (f["curvature_per_m"], f["centre_rad"] % (2 * math.pi))
            self.ack(cid, done, seen)
        self.update_mode()

    def overtake_stops(self, by):
        """C7: a Stop still braking when a Drive is executed ends Rejected(Superseded)."""
        for sid, sess, seen, _ in self.pending_stops:
            if sess is self.session:
                self.ack(sid, V("Rejected", reason=V("Superseded", by=by)), seen)
        self.pending_stops = []

    # --- failsafes (F1-F7) --------------------------------------------------------------
    def latch(self, bits):
        """F2: target zero (decelerating as hard as the drive allows, brake at the stand),
        jet and arm off, preload kept; FailsafeRaised with the new bits."""
        new = bits & ~self.failsafes
        if not new:
            return
        self.failsafes |= new
        self.target = 0.0
        self.arm_target = 0.0
        self.jet_on = False
        self.jet_setpoint = 0.0
        log("failsafe latched:", bits_str(new))
        # F2: bits latched in the same control cycle (one pass of the main loop: the
        # frames received, then tick) are reported in one FailsafeRaised, sent at the end
        # of the cycle's tick (report_raised).
        self.raised_this_cycle |= new
        self.update_mode()

    def report_raised(self):
        if self.raised_this_cycle:
            self.event("Critical", V("FailsafeRaised", failsafes=self.raised_this_cycle))
            self.raised_this_cycle = 0

    # --- periodic work ------------------------------------------------------------------
    def tick(self, now):
        dt = max(0.0, now - self.last_tick)
        self.last_tick = now

        # W4: with the watchdog armed, no station Heartbeat for link_timeout_s latches
        # link_loss (checked every TICK, well inside the 100 ms allowed)
        # P4: a link_timeout_s lowered below the silence already passed latches here, at
        # the next check
        if (self.watchdog_armed and not self.failsafes & LINK_LOSS
                and now - self.last_feed > self.param(P_LINK_TIMEOUT)):
            self.latch(LINK_LOSS)

        # F5: the robot latches by itself, each within 1 s of its cause (also at boot,
        # with no session: such events are not sent, H2)
        causes = self.causes()
        for bit in (LEAK, UNDERVOLTAGE, OVER_TEMPERATURE, MOTOR_FAULT):
            if causes & bit:
                since = self.cause_since.setdefault(bit, now)
                if now - since >= CAUSE_LATCH_S and not self.failsafes & bit:
                    self.latch(bit)
            else:
                self.cause_since.pop(bit, None)

        self.step_plant(dt)

        # F5 stall: the wheels turning without motion for 2 s
        if self.drive_speed != 0 and self.speed == 0:
            if self.spinning_since is None:
                self.spinning_since = now
            if now - self.spinning_since >= STALL_AFTER_S and not self.failsafes & STALL:
                self.latch(STALL)
        else:
            self.spinning_since = None

        # C3: a Stop in progress is Done when the robot stands (speed zero, brake on),
        # also when a failsafe latched meanwhile (F2); C4: InProgress until then.
        still = []
        for sid, sess, seen, last in self.pending_stops:
            if sess is not self.session:
                continue                     # H5: acks of an ended session are not sent
            if self.standing():
                self.ack(sid, V("Done"), seen)
                if self.link:                # C3: no telemetry from before the stand
                    self.link.drop_waiting_telemetry()   # goes out after this Done
            elif now - last >= IN_PROGRESS_EVERY:
                self.ack(sid, V("InProgress"), seen)
                still.append((sid, sess, seen, now))
            else:
                still.append((sid, sess, seen, last))
        self.pending_stops = still

        self.update_mode()
        self.report_raised()                 # F2: one FailsafeRaised for the cycle

        if self.session is not None:
            # W1: a Heartbeat every robot.heartbeat_period (an answer, O1)
            if now >= self.next_heartbeat:
                self.answer(V("Heartbeat", robot_time=self.micros(now), mode=(self.mode, {}),
                              failsafes=self.failsafes))
                self.next_heartbeat += HEARTBEAT_PERIOD
                if self.next_heartbeat < now:
                    self.next_heartbeat = now + HEARTBEAT_PERIOD
            # W6: Telemetry at the telemetry_rate_hz parameter as applied (P2), from the
            # accepted handshake on (fewer only when O1 drops frames)
            if now >= self.next_telemetry and self.link:
                self.link.send_telemetry(self.telemetry(now))
                period = 1.0 / self.param(P_TELEMETRY_RATE)
                self.next_telemetry += period
                if self.next_telemetry < now:
                    self.next_telemetry = now + period

    def step_plant(self, dt):
        a = self.param(P_MAX_ACCEL)
        if self.failsafes:
            a = max(a, DRIVE_MAX_DECEL_M_S2)   # F2: as hard as the drive allows
        old_body = self.speed
        old_drive = self.drive_speed
        if self.target != self.drive_speed:
            self.brake = False
            step = a * dt
            if abs(self.target - self.drive_speed) <= step:
                self.drive_speed = self.target
            else:
                self.drive_speed += step if self.target > self.drive_speed else -step
        self.speed = 0.0 if self.snagged else self.drive_speed
        if self.drive_speed == 0 and self.target == 0:
            self.brake = True                # the brake holds at the stand
        self.accel = (self.speed - old_body) / dt if dt > 0 else 0.0
        # Section 6 odometry_m: the wheels' travel, signed (down reversing, on while they
        # slip), from 0 at power-up
        self.odometry += 0.5 * (old_drive + self.drive_speed) * dt

        def ramp(x, goal, rate):
            step = rate * dt
            return goal if abs(goal - x) <= step else x + (step if goal > x else -step)

        self.arm_rpm = ramp(self.arm_rpm, self.arm_target, ARM_RATE_RPM_S)
        self.jet_pa = ramp(self.jet_pa, self.jet_setpoint, JET_RATE_PA_S)
        for i in range(2):
            self.compression[i] = ramp(self.compression[i], self.preload_target[i],
                                       PRELOAD_RATE_M_S)

    def update_mode(self):
        """Section 6, Mode: Failsafe (any bit latched, whatever the motion), Driving (a
        drive target not zero), Stopping (target zero, still moving), Idle (standing)."""
        if self.failsafes:
            mode = "Failsafe"
        elif self.target != 0:
            mode = "Driving"
        elif not self.standing():
            mode = "Stopping"
        else:
            mode = "Idle"
        if mode != self.mode:
            old, self.mode = self.mode, mode
            self.event("Info", V("ModeChanged", **{"from": (old, {}), "to": (mode, {})}))

    def telemetry(self, now):
        kappa, psi = self.bend
        moving = self.speed != 0
        force_total = (math.copysign(RESISTANCE_N, self.drive_speed)
                       if self.drive_speed != 0 else 0.0) + MASS_KG * self.accel
        wheels = []
        weight_share = MASS_KG * 9.81 / 2    # per frame
        for i in range(6):
            ratio = wheel_speed_ratio(i, self.roll, kappa, psi, PIPE_DIAMETER_M)
            c = self.compression[i // 3]
            phi = self.roll + WHEEL_OFFSETS[i % 3]
            normal = SPRING_N_PER_M * c + weight_share * max(0.0, -math.cos(phi))
            wheels.append({
                "speed_m_s": self.drive_speed * ratio,   # SetBend: v·R_i/R, none scrubs
                "torque_nm": 0.0 if (self.motor_fault and i == 0)
                else force_total * WHEEL_RADIUS_M / 6,
                "compression_m": c,
                "normal_force_n": normal,
            })
        power = 250.0 + abs(force_total * self.drive_speed) / 0.8 + 40.0 * abs(self.arm_rpm) \
            + self.jet_pa * 1e-4
        if self.drive_speed != 0 and not moving:
            slip = 1.0                       # spinning in place
        else:
            slip = 0.02 if moving else 0.0
        return V("Telemetry",
                 robot_time=self.micros(now),
                 odometry_m=self.odometry,
                 speed_m_s=self.measured_speed(),   # C3: below 0.001 m/s reads 0
                 wheels=wheels,
                 roll_rad=self.roll,
                 pitch_rad=self.pitch,
                 arm_rpm=self.arm_rpm,
                 jet_pressure_pa=self.jet_pa,
                 supply_voltage_v=self.supply_voltage(),
                 supply_power_w=power,
                 cabin_temp_c=self.cabin_temps(),
                 leak=self.leak_wet,
                 mode=(self.mode, {}),
                 failsafes=self.failsafes,
                 slip=slip)

    def stdin_command(self, line):
        words = line.split()
        if not words:
            return True
        if words[0] == "quit":
            return False
        conditions = {"leak": "leak_wet", "undervoltage": "supply_sagged",
                      "overtemp": "motor_bay_hot", "motor": "motor_fault",
                      "snag": "snagged"}
        if len(words) == 2 and words[0] in conditions and words[1] in ("on", "off"):
            setattr(self, conditions[words[0]], words[1] == "on")
            print("OK %s %s" % tuple(words), flush=True)
        else:
            print("ERR unknown command: %s" % line.strip(), flush=True)
        return True


# --------------------------------------------------------------------------------------
# Main loop: one thread, a selector over the listener, the connection and stdin
# --------------------------------------------------------------------------------------

def serve(host, port, leak, telemetry_cap_hz=None):
    running = [True]

    def stop(*_):
        running[0] = False
    signal.signal(signal.SIGTERM, stop)      # before the port is announced
    signal.signal(signal.SIGINT, stop)

    robot = Robot(leak=leak, telemetry_cap_hz=telemetry_cap_hz)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind((host, port))
    listener.listen(4)
    listener.setblocking(False)
    h, p = listener.getsockname()
    print("TCP %s:%d" % (h, p), flush=True)

    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ, "listen")
    stdin_fd = sys.stdin.fileno()
    stdin_buf = b""                          # raw reads: several lines may come at once
    try:
        sel.register(stdin_fd, selectors.EVENT_READ, "stdin")
    except (ValueError, PermissionError, OSError):
        pass

    registered = None   # socket registered for the current link
    while running[0]:
        link = robot.link
        if link is not registered:
            if registered is not None:
                try:
                    sel.unregister(registered_sock)
                except (KeyError, ValueError):
                    pass
                registered = None
            if link is not None:
                registered_sock = link.sock
                sel.register(link.sock, selectors.EVENT_READ, "link")
                registered = link
        if registered is not None:
            want = selectors.EVENT_READ | (selectors.EVENT_WRITE if link.pending() else 0)
            sel.modify(registered_sock, want, "link")
        try:
            events = sel.select(TICK)
        except InterruptedError:
            continue
        for key, mask in events:
            if key.data == "listen":
                try:
                    conn, addr = listener.accept()
                except BlockingIOError:
                    continue
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)   # 5.1: MUST
                log("connection from", addr)
                robot.stats["connections"] += 1
                if registered is not None:
                    sel.unregister(registered_sock)
                    registered = None
                # 5.1: a new connection replaces the old one (ending its session: a robot
                # has at most one session, across links) and needs a new Hello
                robot.new_link(Link(conn, robot.stats))
            elif key.data == "stdin":
                chunk = os.read(stdin_fd, 4096)
                if not chunk:
                    sel.unregister(stdin_fd)
                stdin_buf += chunk
                while b"\n" in stdin_buf:
                    line, stdin_buf = stdin_buf.split(b"\n", 1)
                    if not robot.stdin_command(line.decode(errors="replace")):
                        running[0] = False
            elif key.data == "link" and robot.link is registered and registered:
                if mask & selectors.EVENT_READ:
                    try:
                        data = registered_sock.recv(65536)
                    except (BlockingIOError, InterruptedError):
                        data = None
                    except OSError:
                        data = b""
                    if data == b"":
                        log("connection closed")
                        sel.unregister(registered_sock)
                        registered = None
                        robot.drop_link()
                        continue
                    if data:
                        robot.on_bytes(data)
                        robot.link.flush()   # answers go out at once (C3, W5, O1)
        robot.tick(time.monotonic())
        if robot.link:
            robot.link.flush()
            if robot.link.closed:
                if registered is not None:
                    sel.unregister(registered_sock)
                    registered = None
                robot.drop_link()
    robot.drop_link()
    s = robot.stats
    print("STATS " + " ".join("%s=%d" % kv for kv in sorted(s.items())), file=sys.stderr,
          flush=True)
    print("COMMANDS executed %d rejected %d duplicates %d"
          % (s["executed"], s["rejected"], s["duplicates"]), file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------
# Self-test: WIRE.md section 8
# --------------------------------------------------------------------------------------

def _wheel(torque, force):
    return {"speed_m_s": 0.05, "torque_nm": torque, "compression_m": 0.031219,
            "normal_force_n": force}


VECTORS = [
    # (name, envelope type, seq, message, frame hex as printed in WIRE.md)
    ("hello", DOWN_ENVELOPE, 0, V("Hello", version=3, schema=13012525289636200671),
     "01 01 10 03 df 81 b6 fc eb d9 f1 ca b4 01 d1 a0 cf 57 00"),
    ("hello_ack", UP_ENVELOPE, 0,
     V("HelloAck", version=3, schema=13012525289636200671, accepted=True),
     "01 01 11 03 df 81 b6 fc eb d9 f1 ca b4 01 01 f9 f2 86 54 00"),
    ("station_heartbeat", DOWN_ENVELOPE, 1, V("Heartbeat", station_time=1500000),
     "0a 01 01 e0 c6 5b dc 91 05 8b 00"),
    ("drive", DOWN_ENVELOPE, 2, V("Command", id=7, command=V("Drive", velocity_m_s=0.05)),
     "04 02 03 07 09 cd cc 4c 3d d6 e7 dc 13 00"),
    ("set_bend", DOWN_ENVELOPE, 3,
     V("Command", id=9, command=V("SetBend", curvature_per_m=0.5, centre_rad=1.5707964)),
     "05 03 03 09 09 01 01 0a 3f db 0f c9 3f c7 f8 39 b0 00"),
    ("ack_done", UP_ENVELOPE, 300, V("Ack", id=7, status=V("Done")),
     "0a ac 02 03 07 02 b3 04 f5 7a 00"),
    ("ack_rejected", UP_ENVELOPE, 301,
     V("Ack", id=8, status=V("Rejected", reason=V(
         "OutOfRange", field=V("velocity_m_s"), value=0.5, min=-0.083333336,
         max=0.083333336))),
     "06 ad 02 03 08 03 01 01 01 01 0e 3f ab aa aa bd ab aa aa 3d 31 ea 37 92 00"),
    ("ack_superseded", UP_ENVELOPE, 302,
     V("Ack", id=10, status=V("Rejected", reason=V("Superseded", by=12))),
     "0c ae 02 03 0a 03 06 0c 06 19 87 b2 00"),
    ("param", UP_ENVELOPE, 303,
     V("Param", id=1, value=25.0, min=1.0, max=100.0, writable=True),
     "05 af 02 06 01 01 03 c8 41 01 03 80 3f 01 08 c8 42 01 55 0f cb 9e 00"),
    ("telemetry", UP_ENVELOPE, 1234,
     V("Telemetry", robot_time=60000000, odometry_m=12.5, speed_m_s=0.05,
       wheels=[_wheel(40.0, 2288.4), _wheel(41.0, 2188.4), _wheel(42.0, 2088.4),
               _wheel(43.0, 1988.3999), _wheel(44.0, 1888.3999), _wheel(45.0, 1788.3999)],
       roll_rad=0.01, pitch_rad=0.0, arm_rpm=20.0, jet_pressure_pa=15000000.0,
       supply_voltage_v=380.0, supply_power_w=2500.0, cabin_temp_c=[31.5, 38.0],
       leak=False, mode=V("Driving"), failsafes=0, slip=0.02),
     "08 d2 09 04 80 8e ce 1c 01 0b 48 41 cd cc 4c 3d cd cc 4c 3d 01 0f 20 42 fd be ff 3c"
     " 66 06 0f 45 cd cc 4c 3d 01 0f 24 42 fd be ff 3c 66 c6 08 45 cd cc 4c 3d 01 0f 28 42"
     " fd be ff 3c 66 86 02 45 cd cc 4c 3d 01 0f 2c 42 fd be ff 3c cc 8c f8 44 cd cc 4c 3d"
     " 01 0f 30 42 fd be ff 3c cc 0c ec 44 cd cc 4c 3d 01 0f 34 42 fd be ff 3c cc 8c df 44"
     " 0a d7 23 3c 01 01 01 01 01 07 a0 41 c0 e1 64 4b 01 03 be 43 04 40 1c 45 01 03 fc 41"
     " 01 03 18 42 02 01 09 0a d7 a3 3c 9f dd ce 9b 00"),
]


def normalize(t, v):
    """Round every f32 of an expected value to binary32, as the decoder returns it."""
    if t == F32:
        return f32(v)
    if isinstance(t, str):
        return v
    if t[0] == "struct":
        return {n: normalize(ft, v[n]) for n, ft in t[1]}
    if t[0] == "array":
        return [normalize(t[1], x) for x in v]
    name, fields = v
    vfields = dict(t[1])[name]
    return (name, {n: normalize(ft, fields[n]) for n, ft in vfields})


def self_test():
    failures = 0

    def check(ok, what):
        nonlocal failures
        print("%s  %s" % ("ok  " if ok else "FAIL", what))
        if not ok:
            failures += 1

    check(crc32(b"123456789") == 0xCBF43926, "CRC-32 check value 0xCBF43926")
    check(bytes(_enc(U16, 300)) == b"\xac\x02", "varint 300 -> ac 02")
    check(bytes(_enc(F32, 0.05)) == bytes.fromhex("cdcc4c3d"), "f32 0.05 -> cd cc 4c 3d")
    check(13012525289636200671 == SCHEMA_FINGERPRINT, "fingerprint constant 0x%016x"
          % SCHEMA_FINGERPRINT)

    # If WIRE.md is where it is in the repository, make sure the copies above match it.
    doc_frames = {}
    wire = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "protocol",
                        "WIRE.md")
    if os.path.exists(wire):
        text = open(wire, encoding="utf-8").read()
        for m in re.finditer(r"```hex (\w+)\n(.*?)```", text, re.S):
            doc_frames[m.group(1)] = bytes.fromhex("".join(m.group(2).split()))
        check(set(doc_frames) == {v[0] for v in VECTORS},
              "WIRE.md has exactly these vectors: %s" % ", ".join(sorted(doc_frames)))

    for name, env_t, seq, msg, hexframe in VECTORS:
        expected = bytes.fromhex(hexframe.replace(" ", ""))
        if name in doc_frames:
            check(doc_frames[name] == expected, "%s: embedded copy equals WIRE.md" % name)
        frame = encode_frame(env_t, seq, msg)
        check(frame == expected, "%s: encoder reproduces the %d-byte frame" %
              (name, len(expected)))
        if frame != expected:
            print("     got      " + frame.hex(" "))
            print("     expected " + expected.hex(" "))
        # The decoder through the receiver's whole path: deframer, COBS, CRC, postcard.
        stats = collections.Counter()
        raw = Deframer(stats).feed(b"\x00" + expected)   # a leading lone 0x00 is skipped
        env = decode_frame(env_t, raw[0]) if len(raw) == 1 else None
        want = normalize(env_t, {"seq": seq, "msg": msg})
        check(env == want, "%s: decoder reads it back (seq %d, %s)" % (name, seq, msg[0]))
        # Any corruption is caught by the CRC or framing.
        bad = bytearray(expected)
        bad[len(bad) // 2] ^= 0x10
        try:
            decode_frame(env_t, Deframer(stats).feed(bytes(bad))[0])
            caught = False
        except (FrameError, IndexError):
            caught = True
        check(caught, "%s: a flipped bit is refused" % name)

    # Section 1.4: a 512-byte frame is accepted, a 513-byte one dropped as oversize.
    stats = collections.Counter()
    d = Deframer(stats)
    got = d.feed(b"\x01" * 511 + b"\x00")
    check(len(got) == 1 and len(got[0]) == 511, "a frame of exactly 512 bytes is collected")
    got = d.feed(b"\x01" * 512 + b"\x05\x00" + expected)
    check(stats["rx_oversize"] == 1 and len(got) == 1 and got[0] == expected[:-1],
          "a 513-byte frame is dropped up to the next 0x00, the next frame is read")
    # Section 2: COBS with blocks of 254 bytes round-trips; after a final 255 block the
    # encoder adds no trailing 01 block, and the decoder accepts the frame either way.
    for n in (0, 1, 253, 254, 255, 508, 600):
        run = bytes((i % 255) + 1 for i in range(n))
        for data in (run, run + b"\x00", run + b"\x00" + bytes([7] * n)):
            enc = cobs_encode(data)
            check(0 not in enc and cobs_decode(enc) == data,
                  "COBS round trip, %d-byte run, %d bytes" % (n, len(data)))
    run = bytes([7] * 254)
    check(cobs_encode(run) == b"\xff" + run, "COBS: no trailing 01 block after a 255 block")
    check(cobs_decode(b"\xff" + run + b"\x01") == run, "COBS: a trailing 01 block is accepted")
    # Section 3: a longer varint MAY be accepted; one that overflows its type MUST not.
    check(decode(U16, Reader(b"\x80\x00")) == 0, "varint: overlong 80 00 read as 0")
    for t, data, what in ((U16, b"\xff\xff\x04", "u16 past 65535"),
                          (U16, b"\x80\x80\x80\x00", "u16 in 4 bytes"),
                          (U32, b"\xff\xff\xff\xff\x10", "u32 past 2^32-1"),
                          (U32, b"\x80\x80\x80\x80\x80\x00", "u32 in 6 bytes"),
                          (U64, b"\xff" * 9 + b"\x02", "u64 past 2^64-1")):
        try:
            decode(t, Reader(data))
            refused = False
        except DecodeError:
            refused = True
        check(refused, "varint: %s refused" % what)
    check(decode(U64, Reader(b"\xff" * 9 + b"\x01")) == (1 << 64) - 1, "varint: u64 max read")
    # Section 6, SetBend reference: d = 1.4 m, R = 2.1 m, roll 0, ψ_b = π/2.
    ratios = [wheel_speed_ratio(i, 0.0, 1 / 2.1, math.pi / 2, 1.4) for i in range(3)]
    check(all(abs(r - w) < 5e-5 for r, w in zip(ratios, (1.0, 1.2887, 0.7113))),
          "SetBend wheel ratios %s (1, 1.2887, 0.7113)" % ", ".join("%.4f" % r for r in ratios))
    # C6: an OutOfRange carries the value received bit for bit, a signalling NaN too.
    snan = bytes.fromhex("0100807f")
    v = decode(F32, Reader(snan))
    msg = V("Ack", id=1, status=V("Rejected", reason=V(
        "OutOfRange", field=V("velocity_m_s"), value=v, min=-f32(MAX_SPEED),
        max=f32(MAX_SPEED))))
    body = bytearray()
    encode(UP_ENVELOPE, {"seq": 0, "msg": msg}, body)
    check(snan in bytes(body), "C6: a signalling NaN 7f800001 goes back bit for bit")
    check(bytes(_enc(F32, TWO_PI)) == bytes.fromhex("db0fc940"), "C6: 2π as f32 0x40c90fdb")
    # P2 with --telemetry-cap-hz 20: limits kept, value clamped from boot.
    capped = make_params(20)[P_TELEMETRY_RATE]
    check((capped.value, capped.min, capped.max) == (20.0, 1.0, 100.0),
          "telemetry cap 20: telemetry_rate_hz 20 within 1-100")
    print("self-test: %s" % ("PASS" if failures == 0 else "%d FAILED" % failures))
    return failures == 0


def _enc(t, v):
    out = bytearray()
    encode(t, v, out)
    return out


def main():
    global VERBOSE
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tcp", metavar="HOST:PORT", help="listen here (port 0 picks one)")
    ap.add_argument("--leak", action="store_true", help="the leak sensor is wet from boot")
    ap.add_argument("--self-test", action="store_true", help="check WIRE.md's test vectors")
    ap.add_argument("--telemetry-cap-hz", metavar="N", type=float,
                    help="apply at most N Hz of telemetry whatever SetParam asks within "
                    "the 1-100 Hz limits; the Param answer says the rate applied (P2)")
    ap.add_argument("--verbose", "-v", action="store_true", help="log on stderr")
    args = ap.parse_args()
    if args.telemetry_cap_hz is not None and not 1 <= args.telemetry_cap_hz:
        ap.error("--telemetry-cap-hz must be at least 1 (the parameter's minimum)")
    VERBOSE = args.verbose
    if args.self_test:
        sys.exit(0 if self_test() else 1)
    if not args.tcp:
        ap.error("--tcp HOST:PORT is required (or --self-test)")
    host, _, port = args.tcp.rpartition(":")
    serve(host, int(port), args.leak, args.telemetry_cap_hz)


if __name__ == "__main__":
    main()
