#!/usr/bin/env python3
"""Print cyclomon alarms as they are raised: a small Zenoh client outside cyclomon.

    pip install 'eclipse-zenoh~=1.10.0'
    python3 cyclomon_alarms.py                       # every machine, tcp/127.0.0.1:7447
    python3 cyclomon_alarms.py --machine press-3 --format text
    python3 cyclomon_alarms.py --history --machine press-3   # recent alarms first
    python3 cyclomon_alarms.py --connect tcp/192.0.2.10:7447 --user observer
    python3 cyclomon_alarms.py --zenoh-config observer.json5   # TLS, other settings
    python3 cyclomon_alarms.py --decode < alarm.bin  # one protobuf Alarm, no network

It subscribes to `{prefix}/{machine}/alarm` (docs/reference.md §5; by default
`cyclomon/*/alarm`, every machine) and prints one line per alarm, i.e. per
state transition of one indicator on one machine.

Payloads, told apart by the sample's Zenoh encoding:
* `application/protobuf` with schema `cyclomon.v1.Alarm` or none (the daemon's
  default, `alarm_encoding = "protobuf"`): decoded here by a small pure-Python
  reader of the protobuf wire format for the messages `Alarm` and
  `AlarmHistory` of proto/cyclomon/v1/alarm.proto, so neither protoc nor the
  protobuf package is needed. Fields this client does not know are skipped
  (a newer daemon may add some); a truncated or malformed payload is reported
  on stderr in one line and skipped.
* `application/json` (`alarm_encoding = "json"`): one JSON object.
Either way the line printed is the same JSON object, the form `cyclomon watch
--json` prints: the keys of docs/reference.md §6 (machine, indicator, order, suspect,
level, previous_level, value, alert, danger, speed_hz, torque_nm,
block_start_ns, block_end_ns, calibration_id, time_ns) and suspects,
operating_point, scale, reason, alarm_sequence, latched, operator, cleared
(who acknowledged, on the records an acknowledgement made), and for a component
alarm (indicator housing_pin, disc_lobe, output_roller, eccentric, mesh) its
evidence (the family indicators that rose, by how much over their alert limit),
score and explanation (why several suspects remain), and for a rising pin, lobe or
roller alarm location ({"housing_pin": 7}, null when none) and locations (each
located part with its test's figures). Levels are ok, alert,
danger, not_ok, inactive (null if unset); a NaN value is null. A JSON alarm
is printed as received; missing keys are reported on stderr, the line is
still printed. `--format text` prints a short sentence instead.

Whom it believes (docs/deploy.md, "Whom the clients trust"): it follows the
daemons' liveliness tokens `{prefix}/@daemon/{instance}/{zid}` and prints an
alarm only if the daemon it names (its `instance` and `daemon_zid`) holds a
live token and the sample's source info (a history reply's replier id) says
that session sent it; the line then has `"trust": "daemon"`. An alarm whose
sender cannot be told (no source info, or a daemon older than the session id)
is printed with `"trust": "cannot_tell"` and the reason on stderr. Any other
alarm is not printed; stderr says which and why. This is a check, not
authentication: only a router's access control makes the daemon's keys its own.

Nothing lost across router outages (docs/deploy.md, "Router outages"): the
alarm subscriber is a zenoh-ext advanced subscriber (`zenoh.ext`, eclipse-zenoh
1.x). At start it asks the daemon's alarm publishers for their cache (the last
`publish.alarm_cache` alarms of each machine: a client started late catches
up), it follows the publishers' liveliness tokens (a publisher back after a
router outage is asked again) and heartbeats (an alarm number it has not
received is asked for), and it delivers each publisher's alarms once and in
order. Each alarm is then printed once per (instance, machine,
alarm_sequence), in order: a restarted daemon puts again the alarms it had not
confirmed; a number that never arrives is named on stderr ("MISSED ..."), and
so is a loss zenoh-ext reports; the exit status is then 4. The rules are those
of src/service/alarm_order.rs (class AlarmOrder below).

`--history` first asks the queryable `{prefix}/{machine}/alarm/history` for
the recent alarms (oldest first, up to `alarms.history_len`, kept across
daemon restarts); an alarm printed from the history is not printed again.

Connection: client mode to the endpoint (default tcp/127.0.0.1:7447, where
`cyclomon demo` and `cyclomon run` listen by default), multicast scouting off.
Against a router with access control (deploy/zenoh/zenohd.json5) give
`--user NAME`; the password is read from the environment variable
CYCLOMON_ZENOH_PASSWORD (not from the command line, which other users can
see). `--zenoh-config FILE` loads a complete Zenoh JSON5 config instead
(`--connect`, if given, still replaces its endpoints).

Exit status: 0 on Ctrl-C/SIGTERM, after --timeout, or once --count alarms were
printed; 4 if alarms were missed (the MISSED lines on stderr); 1 if the session
cannot be opened or --count was not reached before --timeout; 64 on a usage
error. With --decode: 0 if the payload on stdin decodes, 65 if not.
"""

import argparse
import collections
import json
import math
import os
import queue
import signal
import struct
import sys
import threading
import time

ALARM_KEYS = (
    "machine",
    "indicator",
    "order",
    "suspect",
    "level",
    "previous_level",
    "value",
    "alert",
    "danger",
    "speed_hz",
    "torque_nm",
    "block_start_ns",
    "block_end_ns",
    "calibration_id",
    "time_ns",
)
JSON_ENCODINGS = {"application/json", "text/json"}
PROTOBUF_ENCODING = "application/protobuf"
ALARM_SCHEMA = "cyclomon.v1.Alarm"
HISTORY_SCHEMA = "cyclomon.v1.AlarmHistory"
EX_USAGE = 64
EX_DATAERR = 65
EX_MISSED = 4
# How long an alarm whose daemon's token is not seen (yet) is held before it is dropped as
# not a live daemon's, and how many at most.
TOKEN_WAIT_S = 5.0
HELD_MAX = 10000

# enum Level and enum AmplitudeScale of alarm.proto, as JSON names.
LEVEL_NAMES = {1: "ok", 2: "alert", 3: "danger", 4: "not_ok", 5: "inactive"}
SCALE_NAMES = {0: "unspecified", 1: "model_units", 2: "calibration_file", 3: "learned", 4: "learning"}


# --- protobuf wire format -------------------------------------------------------------------
# https://protobuf.dev/programming-guides/encoding/: a message is a sequence of
# (tag, value) records, tag = field_number << 3 | wire_type. Wire types: 0 varint,
# 1 fixed 64-bit (little endian), 2 length-delimited, 3/4 start/end group
# (deprecated), 5 fixed 32-bit. A repeated field is its records in order; for a
# non-repeated field the last record wins; an absent field has its default.

VARINT, FIXED64, LEN, SGROUP, EGROUP, FIXED32 = 0, 1, 2, 3, 4, 5


class DecodeError(ValueError):
    """The bytes are not a valid encoding of the message (truncated or malformed)."""


_STDERR = threading.Lock()


def note(message):
    """One line on stderr, whole: Zenoh's callback threads and the main thread write notes,
    and print() writes a line's text and its newline apart, so two lines could mix."""
    with _STDERR:
        sys.stderr.write(message + "\n")
        sys.stderr.flush()


def read_varint(buf, pos, end):
    """Returns (value, new position) of the base-128 varint at `pos` (at most 10 bytes)."""
    value = 0
    for i in range(10):
        if pos >= end:
            raise DecodeError(f"truncated varint at byte {pos}")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << (7 * i)
        if b < 0x80:
            if value >= 1 << 64:
                raise DecodeError(f"varint ending at byte {pos - 1} is longer than 64 bits")
            return value, pos
    raise DecodeError(f"varint at byte {pos - 10} is longer than 10 bytes")


def read_record(buf, pos, end):
    """Reads the record at `pos`: returns (field number, wire type, value, new position).

    Values: int for a varint, bytes (8 or 4) for the fixed types, a memoryview
    for a length-delimited record, None for a group (skipped, with its content).
    """
    at = pos
    tag, pos = read_varint(buf, pos, end)
    number, wire = tag >> 3, tag & 7
    if number == 0:
        raise DecodeError(f"field number 0 at byte {at}")
    if wire == VARINT:
        value, pos = read_varint(buf, pos, end)
    elif wire in (FIXED64, FIXED32):
        size = 8 if wire == FIXED64 else 4
        if pos + size > end:
            raise DecodeError(f"field {number}: truncated {size * 8}-bit value at byte {pos}")
        value, pos = bytes(buf[pos:pos + size]), pos + size
    elif wire == LEN:
        size, pos = read_varint(buf, pos, end)
        if size > end - pos:
            raise DecodeError(f"field {number}: {size} bytes announced at byte {pos}, "
                              f"only {end - pos} left")
        value, pos = buf[pos:pos + size], pos + size
    elif wire == SGROUP:
        value = None
        while True:
            if pos >= end:
                raise DecodeError(f"group {number} opened at byte {at} is not closed")
            inner, inner_wire, _, pos = read_record(buf, pos, end)
            if inner_wire == EGROUP:
                if inner != number:
                    raise DecodeError(f"group {number} opened at byte {at} closed as {inner}")
                break
    elif wire == EGROUP:
        value = None  # the caller checks that a group is open
    else:
        raise DecodeError(f"field {number}: wire type {wire} at byte {at} does not exist")
    return number, wire, value, pos


def records(buf):
    """Yields (field number, wire type, value) of every record of a message."""
    buf = memoryview(buf)
    pos, end = 0, len(buf)
    while pos < end:
        at = pos
        number, wire, value, pos = read_record(buf, pos, end)
        if wire == EGROUP:
            raise DecodeError(f"end of group {number} at byte {at} without a start")
        if wire != SGROUP:
            yield number, wire, value


def as_string(number, value):
    try:
        return bytes(value).decode("utf-8")
    except UnicodeDecodeError as e:
        raise DecodeError(f"field {number}: not UTF-8 ({e.reason} at byte {e.start})") from None


def as_double(value):
    return struct.unpack("<d", value)[0]


def as_int64(value):
    return value - (1 << 64) if value >= 1 << 63 else value


def as_int32(value):
    # int32 and enums: the low 32 bits, two's complement (negative ones use 10 bytes).
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value >= 1 << 31 else value


# Alarm: field number -> (JSON key, wire type, converter). Repeated: suspects, cleared.
ALARM_FIELDS = {
    1: ("machine", LEN, as_string),
    2: ("indicator", LEN, as_string),
    3: ("order", FIXED64, lambda n, v: as_double(v)),
    4: ("suspects", LEN, as_string),
    5: ("level", VARINT, lambda n, v: as_int32(v)),
    6: ("previous_level", VARINT, lambda n, v: as_int32(v)),
    7: ("value", FIXED64, lambda n, v: as_double(v)),
    8: ("alert", FIXED64, lambda n, v: as_double(v)),
    9: ("danger", FIXED64, lambda n, v: as_double(v)),
    10: ("speed_hz", FIXED64, lambda n, v: as_double(v)),
    11: ("torque_nm", FIXED64, lambda n, v: as_double(v)),
    12: ("operating_point", LEN, as_string),
    13: ("block_start_ns", VARINT, lambda n, v: as_int64(v)),
    14: ("block_end_ns", VARINT, lambda n, v: as_int64(v)),
    15: ("calibration_id", LEN, as_string),
    16: ("scale", VARINT, lambda n, v: as_int32(v)),
    17: ("time_ns", VARINT, lambda n, v: as_int64(v)),
    18: ("reason", LEN, as_string),
    19: ("alarm_sequence", VARINT, lambda n, v: v),
    20: ("latched", VARINT, lambda n, v: v != 0),
    21: ("operator", LEN, as_string),
    22: ("cleared", LEN, as_string),
    23: ("instance", LEN, as_string),
    24: ("daemon_zid", LEN, as_string),
    25: ("evidence", LEN, lambda n, v: decode_evidence(v)),
    26: ("score", FIXED64, lambda n, v: as_double(v)),
    27: ("explanation", LEN, as_string),
    28: ("locations", LEN, lambda n, v: decode_location(v)),
}

# Evidence (a component alarm's indicators that rose): field number -> (key, wire, converter).
EVIDENCE_FIELDS = {
    1: ("indicator", LEN, as_string),
    2: ("level", VARINT, lambda n, v: as_int32(v)),
    3: ("value", FIXED64, lambda n, v: as_double(v)),
    4: ("alert", FIXED64, lambda n, v: as_double(v)),
    5: ("danger", FIXED64, lambda n, v: as_double(v)),
    6: ("over_alert_db", FIXED64, lambda n, v: as_double(v)),
}


def decode_evidence(buf):
    """One `cyclomon.v1.Evidence` -> its JSON object (the form `cyclomon watch --json` prints)."""
    raw = {"indicator": "", "level": 0, "value": 0.0, "alert": 0.0, "danger": 0.0,
           "over_alert_db": 0.0}
    for number, wire, value in records(bytes(buf)):
        spec = EVIDENCE_FIELDS.get(number)
        if spec is None:
            continue
        key, want, convert = spec
        if wire != want:
            raise DecodeError(f"evidence field {number} ({key}): {WIRE_NAMES.get(wire, wire)} "
                              f"record, expected {WIRE_NAMES[want]}")
        raw[key] = convert(number, value)
    return {
        "indicator": raw["indicator"],
        "level": LEVEL_NAMES.get(raw["level"]),
        "value": finite(raw["value"]),
        "alert": finite(raw["alert"]),
        "danger": finite(raw["danger"]),
        "over_alert_db": finite(raw["over_alert_db"]),
    }
# Location (the part a pin, lobe or roller alarm points at): number -> (key, wire, converter).
# `candidates` (3) is a repeated uint32: packed (length-delimited) or one varint per value.
LOCATION_FIELDS = {
    1: ("family", LEN, as_string),
    2: ("index", VARINT, lambda n, v: v),
    4: ("angle_deg", FIXED64, lambda n, v: as_double(v)),
    5: ("confidence", FIXED64, lambda n, v: as_double(v)),
    6: ("statistic", FIXED64, lambda n, v: as_double(v)),
    7: ("limit", FIXED64, lambda n, v: as_double(v)),
    8: ("false_alarm", FIXED64, lambda n, v: as_double(v)),
    9: ("averages", VARINT, lambda n, v: v),
    10: ("period_revs", VARINT, lambda n, v: v),
    11: ("healthy", LEN, as_string),
}


def decode_location(buf):
    """One `cyclomon.v1.Location` -> its JSON object (the form `cyclomon watch --json` prints)."""
    raw = {"family": "", "index": 0, "candidates": [], "angle_deg": 0.0, "confidence": 0.0,
           "statistic": 0.0, "limit": 0.0, "false_alarm": 0.0, "averages": 0,
           "period_revs": 0, "healthy": ""}
    for number, wire, value in records(bytes(buf)):
        if number == 3:
            if wire == VARINT:
                raw["candidates"].append(value)
            elif wire == LEN:
                packed = bytes(value)
                pos = 0
                while pos < len(packed):
                    v, pos = read_varint(packed, pos, len(packed))
                    raw["candidates"].append(v)
            else:
                raise DecodeError(f"location field 3 (candidates): {WIRE_NAMES.get(wire, wire)} "
                                  "record, expected varint or length-delimited")
            continue
        spec = LOCATION_FIELDS.get(number)
        if spec is None:
            continue
        key, want, convert = spec
        if wire != want:
            raise DecodeError(f"location field {number} ({key}): {WIRE_NAMES.get(wire, wire)} "
                              f"record, expected {WIRE_NAMES[want]}")
        raw[key] = convert(number, value)
    out = dict(raw)
    for key in ("angle_deg", "confidence", "statistic", "limit", "false_alarm"):
        out[key] = finite(raw[key])
    return out


WIRE_NAMES = {VARINT: "varint", FIXED64: "64-bit", LEN: "length-delimited", FIXED32: "32-bit"}


def decode_alarm_message(buf):
    """Decodes a protobuf `cyclomon.v1.Alarm` into its raw field values (proto3 defaults)."""
    raw = {
        "machine": "", "indicator": "", "order": 0.0, "suspects": [], "level": 0,
        "previous_level": 0, "value": 0.0, "alert": 0.0, "danger": 0.0, "speed_hz": 0.0,
        "torque_nm": 0.0, "operating_point": "", "block_start_ns": 0, "block_end_ns": 0,
        "calibration_id": "", "scale": 0, "time_ns": 0, "reason": "", "alarm_sequence": 0,
        "latched": False, "operator": "", "cleared": [], "instance": "", "daemon_zid": "",
        "evidence": [], "score": 0.0, "explanation": "", "locations": [],
    }
    for number, wire, value in records(buf):
        spec = ALARM_FIELDS.get(number)
        if spec is None:
            continue  # a field of a newer schema: skipped
        key, want, convert = spec
        if wire != want:
            raise DecodeError(f"field {number} ({key}): {WIRE_NAMES.get(wire, wire)} record, "
                              f"expected {WIRE_NAMES[want]}")
        if key in ("suspects", "cleared", "evidence", "locations"):
            raw[key].append(convert(number, value))
        else:
            raw[key] = convert(number, value)
    return raw


def finite(x):
    return x if math.isfinite(x) else None


def alarm_json(raw):
    """The JSON form of a decoded alarm: the keys and values `cyclomon watch --json` prints."""
    return {
        "machine": raw["machine"],
        "indicator": raw["indicator"],
        "order": raw["order"] if math.isfinite(raw["order"]) else None,
        "suspect": raw["suspects"][0] if raw["suspects"] else None,
        "suspects": list(raw["suspects"]),
        "level": LEVEL_NAMES.get(raw["level"]),
        "previous_level": LEVEL_NAMES.get(raw["previous_level"]),
        "value": finite(raw["value"]),
        "alert": finite(raw["alert"]),
        "danger": finite(raw["danger"]),
        "speed_hz": finite(raw["speed_hz"]),
        "torque_nm": finite(raw["torque_nm"]),
        "operating_point": raw["operating_point"],
        "block_start_ns": raw["block_start_ns"],
        "block_end_ns": raw["block_end_ns"],
        "calibration_id": raw["calibration_id"],
        "scale": SCALE_NAMES.get(raw["scale"], "unspecified"),
        "time_ns": raw["time_ns"],
        "reason": raw["reason"],
        "alarm_sequence": raw["alarm_sequence"],
        "latched": raw["latched"],
        "operator": raw["operator"],
        "cleared": list(raw["cleared"]),
        "instance": raw["instance"],
        "daemon_zid": raw["daemon_zid"],
        "evidence": list(raw["evidence"]),
        "score": finite(raw["score"]),
        "explanation": raw["explanation"],
        "location": ({l["family"]: l["index"] for l in raw["locations"]}
                     if raw["locations"] else None),
        "locations": list(raw["locations"]),
    }


def decode_alarm(buf):
    """Protobuf `cyclomon.v1.Alarm` bytes -> the alarm's JSON object (a dict)."""
    return alarm_json(decode_alarm_message(buf))


def decode_history(buf):
    """Protobuf `cyclomon.v1.AlarmHistory` bytes -> (machine, [alarm JSON objects])."""
    machine, alarms = "", []
    for number, wire, value in records(buf):
        if number == 1 and wire == LEN:
            machine = as_string(number, value)
        elif number == 2 and wire == LEN:
            try:
                alarms.append(decode_alarm(value))
            except DecodeError as e:
                raise DecodeError(f"alarms[{len(alarms)}]: {e}") from None
        elif number in (1, 2):
            raise DecodeError(f"field {number}: {WIRE_NAMES.get(wire, wire)} record, "
                              "expected length-delimited")
    return machine, alarms


# --- whom to believe ---------------------------------------------------------------------------


class LiveDaemons:
    """The daemons whose liveliness token is present, as (instance, zid or None).

    Fed from the Zenoh callback thread and read from the printing thread.
    """

    def __init__(self, prefix):
        self.prefix = prefix
        self.lock = threading.Lock()
        self.ids = set()

    def parse(self, key):
        """`{prefix}/@daemon/{instance}[/{zid}]` -> (instance, zid or None), else None."""
        head = f"{self.prefix}/@daemon/"
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        if not parts[0] or len(parts) > 2 or (len(parts) == 2 and not parts[1]):
            return None
        return parts[0], (parts[1] if len(parts) == 2 else None)

    def update(self, key, alive):
        """Adds or removes the token `key`; the daemon if that changed something."""
        ident = self.parse(key)
        if ident is None:
            return None
        with self.lock:
            if alive and ident not in self.ids:
                self.ids.add(ident)
                return ident
            if not alive and ident in self.ids:
                self.ids.discard(ident)
                return ident
        return None

    def holds(self, instance, zid):
        with self.lock:
            return (instance, zid) in self.ids

    def judge(self, instance, zid, sender):
        """("daemon" | "cannot_tell" | "not_daemon", why): the rules of src/service/trust.rs."""
        with self.lock:
            ids = set(self.ids)
        alive = "; alive: " + ", ".join(
            f"{i} (session {z})" if z else f"{i} (no session id)" for i, z in sorted(ids, key=str)
        ) if ids else "; no daemon is alive"
        if not zid:
            old = [i for i, z in ids if z is None and (not instance or i == instance)]
            if old:
                return "cannot_tell", (f"it names no daemon session and the token of daemon {old[0]} "
                                       "has none either (a daemon older than this client?), so its "
                                       "sender cannot be checked")
            return "not_daemon", (f"it names no daemon session (instance \"{instance}\"), and every "
                                  f"live daemon names its own{alive}")
        if sender is not None and sender != zid:
            return "not_daemon", (f"it claims daemon {instance} (session {zid}) but was sent by "
                                  f"session {sender}")
        if (instance, zid) not in ids:
            return "not_daemon", f"no live daemon is instance \"{instance}\" with session {zid}{alive}"
        if sender is None:
            return "cannot_tell", (f"it claims live daemon {instance} (session {zid}) but carries no "
                                   "sender id, so whether that session sent it cannot be checked")
        return "daemon", ""


# --- once and in order -------------------------------------------------------------------------


class AlarmOrder:
    """Each alarm shown once, in order, per (instance, machine); missed numbers named.

    The rules of src/service/alarm_order.rs: above the last number shown is new (numbers
    skipped are missed, unless it is the first seen); the same number and time_ns again is
    a duplicate; a number reported missed that arrives is late (shown); a lower number with
    a later time means the daemon numbers again from 1 (shown, the count starts over); a
    lower number with an earlier time is from before what this client followed (dropped);
    number 0 is shown unchecked. Returns "new", "late", "restarted", "unnumbered" (shown)
    or "duplicate", "before" (dropped), and the missed (first, last) of a new one.
    """

    REMEMBERED = 4096

    def __init__(self):
        self.tracks = {}
        self.missed_total = 0

    def observe(self, instance, machine, sequence, time_ns):
        if not isinstance(sequence, int) or sequence <= 0:
            return "unnumbered", None
        t = self.tracks.setdefault((instance, machine),
                                   {"last": 0, "last_time": 0, "shown": {}, "missed": set()})
        if t["shown"].get(sequence) == time_ns:
            return "duplicate", None
        missed = None
        if t["last"] == 0 or sequence > t["last"]:
            if t["last"] > 0 and sequence > t["last"] + 1:
                missed = (t["last"] + 1, sequence - 1)
                self.missed_total += missed[1] - missed[0] + 1
                t["missed"].update(range(max(missed[0], missed[1] - self.REMEMBERED + 1),
                                         missed[1] + 1))
                while len(t["missed"]) > self.REMEMBERED:
                    t["missed"].discard(min(t["missed"]))
            verdict = "new"
        elif sequence in t["missed"]:
            t["missed"].discard(sequence)
            self.missed_total -= 1
            self._remember(t, sequence, time_ns)
            return "late", None
        elif isinstance(time_ns, int) and time_ns > t["last_time"]:
            verdict = ("restarted", t["last"])
            t["shown"].clear()
            t["missed"].clear()
        else:
            return "before", None
        t["last"], t["last_time"] = sequence, time_ns if isinstance(time_ns, int) else 0
        self._remember(t, sequence, time_ns)
        if isinstance(verdict, tuple):
            return verdict
        return verdict, missed

    def _remember(self, t, sequence, time_ns):
        t["shown"][sequence] = time_ns
        while len(t["shown"]) > self.REMEMBERED:
            del t["shown"][min(t["shown"])]


# --- output ------------------------------------------------------------------------------------


def parse_args(argv):
    parser = argparse.ArgumentParser(
        description="Print cyclomon alarms (Zenoh key {prefix}/{machine}/alarm) as JSON lines.",
        epilog="Password for --user: environment variable CYCLOMON_ZENOH_PASSWORD.",
    )
    parser.add_argument("--connect", metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to (default tcp/127.0.0.1:7447)")
    parser.add_argument("--prefix", default="cyclomon", help="key prefix (default cyclomon)")
    parser.add_argument("--machine", default="*", help="machine id, or * for every machine (default *)")
    parser.add_argument("--mode", choices=("client", "peer"), default="client",
                        help="Zenoh session mode (default client)")
    parser.add_argument("--user", help="username for user/password authentication")
    parser.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file")
    parser.add_argument("--format", choices=("json", "text"), default="json",
                        help="json: one JSON object a line (default); text: a sentence per alarm")
    parser.add_argument("--history", action="store_true",
                        help="first print the recent alarms of {prefix}/{machine}/alarm/history")
    parser.add_argument("--count", type=int, metavar="N", help="exit after N alarms")
    parser.add_argument("--timeout", type=float, metavar="S", help="exit after S seconds")
    parser.add_argument("--decode", action="store_true",
                        help="no network: decode one protobuf Alarm (or AlarmHistory with "
                             "--history) from stdin and print it")
    args = parser.parse_args(argv)
    for name, value in (("--prefix", args.prefix), ("--machine", args.machine)):
        if not value or "/" in value or any(c in value for c in "?#$ "):
            parser.error(f"{name} must be one key chunk without '/', '?', '#', '$' or spaces, got {value!r}")
    if args.count is not None and args.count < 1:
        parser.error(f"--count must be 1 or more, got {args.count}")
    if args.timeout is not None and not args.timeout > 0:
        parser.error(f"--timeout must be more than 0 seconds, got {args.timeout}")
    if args.user and not os.environ.get("CYCLOMON_ZENOH_PASSWORD"):
        parser.error("--user needs the password in the environment variable CYCLOMON_ZENOH_PASSWORD")
    return args


def zenoh_config(zenoh, args):
    if args.zenoh_config:
        config = zenoh.Config.from_file(args.zenoh_config)
    else:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(args.mode))
        config.insert_json5("scouting/multicast/enabled", "false")
        if not args.connect:
            args.connect = "tcp/127.0.0.1:7447"
    if args.connect:
        config.insert_json5("connect/endpoints", json.dumps([args.connect]))
    if args.user:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(args.user))
        config.insert_json5("transport/auth/usrpwd/password",
                            json.dumps(os.environ["CYCLOMON_ZENOH_PASSWORD"]))
    return config


def split_encoding(encoding):
    """"application/protobuf;cyclomon.v1.Alarm" -> ("application/protobuf", "cyclomon.v1.Alarm")."""
    base, _, schema = str(encoding).partition(";")
    return base.strip().lower(), schema.strip()


def base_encoding(encoding):
    return split_encoding(encoding)[0]


def text_line(alarm):
    def num(key, fmt):
        value = alarm.get(key)
        return format(value, fmt) if isinstance(value, (int, float)) else "?"
    return (
        f"{alarm.get('machine') or '?'} {alarm.get('indicator') or '?'} (order {num('order', '.4g')}): "
        f"{alarm.get('previous_level') or '?'} -> {alarm.get('level') or '?'}, "
        f"value {num('value', '.4g')} (alert {num('alert', '.4g')}, danger {num('danger', '.4g')}), "
        f"suspect {alarm.get('suspect') or 'none'}, speed {num('speed_hz', '.3g')} Hz, "
        f"torque {num('torque_nm', '.3g')} N·m, calibration {alarm.get('calibration_id', '?')}"
        + (f", score {num('score', '+.1f')} dB" if isinstance(alarm.get("score"), (int, float)) else "")
        + (", evidence " + ", ".join(
            f"{e.get('indicator')} {e.get('over_alert_db'):+.1f} dB"
            for e in alarm["evidence"] if isinstance(e.get("over_alert_db"), (int, float)))
           if alarm.get("evidence") else "")
        + (f" ({alarm['explanation']})" if alarm.get("explanation") else "")
        + (", at " + ", ".join(f"{family} {index}" for family, index in alarm["location"].items())
           if isinstance(alarm.get("location"), dict) else "")
        + (f", reason {alarm['reason']}" if alarm.get("reason") else "")
    )


class AlarmPrinter:
    """Turns received samples into output lines; reports what it cannot print."""

    def _note(self, message):
        if self.err is sys.stderr:
            note(message)
        else:
            print(message, file=self.err, flush=True)

    def __init__(self, fmt, out=sys.stdout, err=sys.stderr, judge=None, awaits_token=None):
        self.fmt = fmt
        self.out = out
        self.err = err
        # judge(alarm, sender) -> (trust, why); None: no network, nothing to judge.
        self.judge = judge
        # awaits_token(alarm, sender) -> whether it fails only for want of its daemon's
        # token (not seen yet: after a router outage the recovered alarms may come first).
        self.awaits_token = awaits_token
        self.skipped_encodings = set()
        # Each alarm once and in order (the history's and the live ones alike).
        self.order = AlarmOrder()

    def decode(self, key, encoding, payload, schema_wanted=ALARM_SCHEMA):
        """Payload -> list of alarm objects (dicts), or None after a note on stderr."""
        enc, schema = split_encoding(encoding)
        if enc == PROTOBUF_ENCODING:
            if schema and schema != schema_wanted:
                return self.skip_encoding(key, f"{enc};{schema}", payload, f"expected {schema_wanted}")
            try:
                if schema_wanted == HISTORY_SCHEMA:
                    return decode_history(payload)[1]
                return [decode_alarm(payload)]
            except DecodeError as e:
                self._note(f"{key}: protobuf {schema_wanted} of {len(payload)} bytes is malformed "
                           f"({e}); skipped")
                return None
        if enc not in JSON_ENCODINGS:
            return self.skip_encoding(key, enc, payload, "expected application/protobuf or application/json")
        try:
            value = json.loads(payload.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as e:
            self._note(f"{key}: not valid JSON ({e}); skipped")
            return None
        items = value if schema_wanted == HISTORY_SCHEMA and isinstance(value, list) else [value]
        alarms = []
        for alarm in items:
            if not isinstance(alarm, dict):
                self._note(f"{key}: a JSON {type(alarm).__name__}, not an object; skipped")
                continue
            missing = [k for k in ALARM_KEYS if k not in alarm]
            if missing:
                self._note(f"{key}: alarm without key(s) {', '.join(missing)}")
            alarms.append(alarm)
        return alarms or None

    def skip_encoding(self, key, enc, payload, expected):
        if enc not in self.skipped_encodings:
            self.skipped_encodings.add(enc)
            self._note(f"{key}: {enc} payload of {len(payload)} bytes skipped: {expected}")
        return None

    def emit(self, alarm):
        if self.fmt == "json":
            line = json.dumps(alarm, separators=(",", ":"), ensure_ascii=False)
        else:
            line = text_line(alarm)
        print(line, file=self.out, flush=True)

    def believed(self, key, alarm, sender, may_wait=False):
        """Whether to print `alarm` (sent by session `sender`); marks it with its trust.
        None: wait (`may_wait`, and only its daemon's token is missing)."""
        if self.judge is None:
            return True
        trust, why = self.judge(alarm, sender)
        if trust == "not_daemon" and may_wait and self.awaits_token is not None \
                and self.awaits_token(alarm, sender):
            return None
        if trust == "not_daemon":
            self._note(f"{key}: dropped an alarm (machine {alarm.get('machine')!r}, indicator "
                       f"{alarm.get('indicator')!r}, level {alarm.get('level')!r}) that is not a "
                       f"live daemon's: {why}")
            return False
        if trust == "cannot_tell":
            self._note(f"{key}: cannot tell whether this alarm is the daemon's: {why}")
        alarm["trust"] = trust
        return True

    def in_order(self, alarm):
        """Whether to print a believed alarm (AlarmOrder); says what is missed, late or
        numbered again on stderr."""
        machine, seq = alarm.get("machine"), alarm.get("alarm_sequence")
        instance = alarm.get("instance") or ""
        verdict, missed = self.order.observe(instance, machine, seq, alarm.get("time_ns"))
        if missed is not None:
            self._note(f"MISSED alarm(s) #{missed[0]}..#{missed[1]} of machine {machine} (daemon "
                       f"{instance}): they never reached this client and the daemon no longer "
                       f"offers them; `cyclomon history --machine {machine}` has the recent ones")
        elif verdict == "late":
            self._note(f"alarm #{seq} of machine {machine}, reported missed, arrived late: "
                       "printed now")
        elif verdict == "restarted":
            self._note(f"daemon {instance} numbers the alarms of machine {machine} again from "
                       f"#{seq} (it was at #{missed}): restarted without its state?")
        return verdict not in ("duplicate", "before")

    def handle(self, key, encoding, payload, sender=None, may_wait=False):
        """Print the alarm of one sample; return the number printed (0 or 1), or None to
        be asked again later (see `believed`)."""
        alarms = self.decode(key, encoding, payload)
        if not alarms:
            return 0
        alarm = alarms[0]
        believed = self.believed(key, alarm, sender, may_wait)
        if believed is None:
            return None
        if not believed:
            return 0
        if not self.in_order(alarm):
            return 0
        self.emit(alarm)
        return 1

    def handle_history(self, key, encoding, payload, sender=None):
        """Print the alarms of one history reply; return how many were printed."""
        alarms = self.decode(key, encoding, payload, schema_wanted=HISTORY_SCHEMA) or []
        printed = 0
        for alarm in alarms:
            if not self.believed(key, alarm, sender):
                continue
            if not self.in_order(alarm):
                continue
            self.emit(alarm)
            printed += 1
        return printed


def decode_stdin(args):
    """--decode: one protobuf message from stdin to stdout (a check without a network)."""
    payload = sys.stdin.buffer.read()
    printer = AlarmPrinter(args.format)
    schema = HISTORY_SCHEMA if args.history else ALARM_SCHEMA
    alarms = printer.decode("stdin", f"{PROTOBUF_ENCODING};{schema}", payload, schema_wanted=schema)
    if alarms is None:
        return EX_DATAERR
    for alarm in alarms:
        printer.emit(alarm)
    return 0


def query_history(session, args, printer, limit):
    """Prints the replies of the alarm/history queryable; returns how many alarms were printed."""
    key = f"{args.prefix}/{args.machine}/alarm/history"
    printed = 0
    try:
        replies = session.get(key, timeout=limit)
        for reply in replies:
            if reply.ok is None:
                note(f"{key}: error reply: {reply.err.payload.to_bytes()!r}")
                continue
            s = reply.ok
            replier = reply.replier_id
            sender = str(replier.zid) if replier is not None else None
            printed += printer.handle_history(str(s.key_expr), str(s.encoding), s.payload.to_bytes(),
                                              sender)
    except Exception as e:  # zenoh raises ZError for a failed query
        note(f"{key}: query failed: {e}")
    note(f"history: {printed} alarm(s) from {key}")
    return printed


def declare_alarm_subscriber(session, key, on_sample, on_miss):
    """The alarm subscriber: zenoh-ext's advanced subscriber with history (late joiners,
    publishers back after an outage) and heartbeat recovery, and its miss listener; a plain
    subscriber, said on stderr, where this eclipse-zenoh has no zenoh.ext.

    Returns what must be kept alive (the subscriber and its listener)."""
    try:
        import zenoh.ext as zext
        sub = zext.declare_advanced_subscriber(
            session, key, on_sample,
            history=zext.HistoryConfig(detect_late_publishers=True),
            recovery=zext.RecoveryConfig(heartbeat=True))
    except (ImportError, AttributeError, TypeError) as e:
        note(f"this eclipse-zenoh has no usable zenoh.ext advanced subscriber ({e}): alarms put "
             "while the router was down are not recovered; install eclipse-zenoh~=1.10.0")
        return (session.declare_subscriber(key, on_sample),)
    return sub, sub.sample_miss_listener(on_miss)


def main(argv):
    args = parse_args(argv)
    if args.decode:
        return decode_stdin(args)
    try:
        import zenoh
    except ImportError:
        note("the Python package eclipse-zenoh is missing: pip install 'eclipse-zenoh~=1.10.0'")
        return 1
    zenoh.init_log_from_env_or("error")
    key = f"{args.prefix}/{args.machine}/alarm"
    try:
        config = zenoh_config(zenoh, args)
    except Exception as e:  # zenoh raises ZError (an Exception) for a bad file or value
        note(f"bad Zenoh configuration: {e}")
        return EX_USAGE
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    # The Zenoh callback only copies the sample into a bounded queue: the
    # printing happens on this thread, so a slow terminal never blocks Zenoh.
    samples = queue.Queue(maxsize=10000)
    dropped = [0]

    def on_sample(sample):
        info = sample.source_info
        sender = str(info.source_id.zid) if info is not None else None
        try:
            samples.put_nowait((str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes(),
                                sender))
        except queue.Full:
            dropped[0] += 1

    live = LiveDaemons(args.prefix)
    zenoh_misses = [0]

    def on_miss(miss):
        # From a Zenoh thread: counted here, said at once.
        zenoh_misses[0] += miss.nb
        note(f"MISSED {miss.nb} alarm(s) of the alarm publisher {miss.source} (daemon session "
             f"{miss.source.zid}): no longer in its cache when asked for (raise "
             "publish.alarm_cache); `cyclomon history` still has them")

    def on_token(sample):
        alive = sample.kind == zenoh.SampleKind.PUT
        ident = live.update(str(sample.key_expr), alive)
        if ident is not None:
            name = f"{ident[0]} (session {ident[1]})" if ident[1] else f"{ident[0]} (no session id)"
            note(f"daemon {name} {'is alive' if alive else 'has gone'}")

    checked = {}

    def judge(alarm, sender):
        instance, zid = alarm.get("instance") or "", alarm.get("daemon_zid") or ""
        token = f"{args.prefix}/@daemon/{instance}/{zid}"
        # A token not seen yet may still be on its way: ask for it (bounded, rarely).
        if instance and zid and not live.holds(instance, zid) and \
                time.monotonic() - checked.get(token, -1e9) > 2.0:
            checked[token] = time.monotonic()
            try:
                for reply in session.liveliness().get(token, timeout=0.3):
                    if reply.ok is not None:
                        on_token(reply.ok)
            except Exception as e:  # zenoh raises ZError for a failed query
                note(f"{token}: liveliness query failed: {e}")
        return live.judge(instance, zid, sender)

    try:
        session = zenoh.open(config)
    except Exception as e:
        where = args.connect or args.zenoh_config
        note(f"cannot open a Zenoh session to {where}: {e}")
        return 1
    def awaits_token(alarm, sender):
        instance, zid = alarm.get("instance") or "", alarm.get("daemon_zid") or ""
        return bool(instance and zid and (sender is None or sender == zid)
                    and not live.holds(instance, zid))

    printer = AlarmPrinter(args.format, judge=judge, awaits_token=awaits_token)
    # Received, not yet printed or dropped: (until when it may wait for its daemon's token,
    # the sample). Later alarms wait behind a held one, so the order is kept.
    held = collections.deque()
    printed = 0
    deadline = time.monotonic() + args.timeout if args.timeout else None
    try:
        # Follow the daemons' tokens first: whom to believe.
        # Kept in a name: a subscriber that is dropped is undeclared.
        tokens = session.liveliness().declare_subscriber(f"{args.prefix}/@daemon/**", on_token,
                                                         history=True)
        # Subscribe before asking for the history, so no alarm falls between the two.
        # Kept in a name, like the token subscriber.
        alarm_sub = declare_alarm_subscriber(session, key, on_sample, on_miss)
        note(f"listening on {key}")
        if args.history:
            limit = 5.0 if deadline is None else max(0.1, min(5.0, deadline - time.monotonic()))
            printed += query_history(session, args, printer, limit)
        while not stop.is_set():
            if args.count is not None and printed >= args.count:
                break
            wait = 0.2
            if deadline is not None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                wait = min(wait, remaining)
            try:
                held.append((time.monotonic() + TOKEN_WAIT_S, samples.get(timeout=wait)))
            except queue.Empty:
                pass
            while held and not (args.count is not None and printed >= args.count):
                until, item = held[0]
                may_wait = time.monotonic() < until and len(held) <= HELD_MAX
                got = printer.handle(*item, may_wait=may_wait)
                if got is None:
                    break
                held.popleft()
                printed += got
        # Stopping: what is held is decided now, without waiting.
        while held and not (args.count is not None and printed >= args.count):
            printed += printer.handle(*held.popleft()[1]) or 0
    finally:
        session.close()
    if dropped[0]:
        note(f"{dropped[0]} alarms dropped: output too slow")
    missed = printer.order.missed_total
    if missed or zenoh_misses[0] or dropped[0]:
        note(f"missed alarms: {missed} alarm number(s) never received, {zenoh_misses[0]} reported "
             f"lost by the alarm publishers' caches, {dropped[0]} dropped here")
        return EX_MISSED
    if args.count is not None and printed < args.count:
        note(f"only {printed} of {args.count} alarms before the timeout")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
