#!/usr/bin/env python3
"""Print cyclomon alarms as they are raised: a small Zenoh client outside cyclomon.

    pip install 'eclipse-zenoh~=1.10.0'
    python3 cyclomon_alarms.py                       # every machine, tcp/127.0.0.1:7447
    python3 cyclomon_alarms.py --machine press-3 --format text
    python3 cyclomon_alarms.py --connect tcp/192.0.2.10:7447 --user observer
    python3 cyclomon_alarms.py --zenoh-config observer.json5   # TLS, other settings

It subscribes to `{prefix}/{machine}/alarm` (DESIGN.md §5; by default
`cyclomon/*/alarm`, every machine) and prints one line per alarm, i.e. per
state transition of one indicator on one machine.

Payloads:
* `application/json` (the daemon's `alarm_encoding = "json"`): printed as one
  JSON object a line, as received, with at least the keys of DESIGN.md §6:
  machine, indicator, order, suspect, level, previous_level, value, alert,
  danger, speed_hz, torque_nm, block_start_ns, block_end_ns, calibration_id,
  time_ns. Missing keys are reported on stderr, the line is still printed.
  `--format text` prints a short sentence instead.
* the protobuf form (`cyclomon.v1.Alarm`): not decoded yet. Its decoding is
  added here once the messages in proto/cyclomon/v1 exist; until then such a
  payload is reported on stderr (key, encoding, size) and skipped.

Connection: client mode to the endpoint (default tcp/127.0.0.1:7447, where
`cyclomon demo` and `cyclomon run` listen by default), multicast scouting off.
Against a router with access control (deploy/zenoh/zenohd.json5) give
`--user NAME`; the password is read from the environment variable
CYCLOMON_ZENOH_PASSWORD (not from the command line, which other users can
see). `--zenoh-config FILE` loads a complete Zenoh JSON5 config instead
(`--connect`, if given, still replaces its endpoints).

Exit status: 0 on Ctrl-C/SIGTERM, after --timeout, or once --count alarms were
printed; 1 if the session cannot be opened or --count was not reached before
--timeout; 64 on a usage error.
"""

import argparse
import json
import os
import queue
import signal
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
EX_USAGE = 64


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
    parser.add_argument("--count", type=int, metavar="N", help="exit after N alarms")
    parser.add_argument("--timeout", type=float, metavar="S", help="exit after S seconds")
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


def base_encoding(encoding):
    # "application/json;schema" -> "application/json"
    return str(encoding).split(";", 1)[0].strip().lower()


def text_line(alarm):
    def num(key, fmt):
        value = alarm.get(key)
        return format(value, fmt) if isinstance(value, (int, float)) else "?"
    return (
        f"{alarm.get('machine', '?')} {alarm.get('indicator', '?')} (order {num('order', '.4g')}): "
        f"{alarm.get('previous_level', '?')} -> {alarm.get('level', '?')}, "
        f"value {num('value', '.4g')} (alert {num('alert', '.4g')}, danger {num('danger', '.4g')}), "
        f"suspect {alarm.get('suspect') or 'none'}, speed {num('speed_hz', '.3g')} Hz, "
        f"torque {num('torque_nm', '.3g')} N·m, calibration {alarm.get('calibration_id', '?')}"
    )


class AlarmPrinter:
    """Turns received samples into output lines; reports what it cannot print."""

    def __init__(self, fmt, out=sys.stdout, err=sys.stderr):
        self.fmt = fmt
        self.out = out
        self.err = err
        self.skipped_encodings = set()

    def handle(self, key, encoding, payload):
        """Print one alarm; return True if it was printed."""
        enc = base_encoding(encoding)
        if enc not in JSON_ENCODINGS:
            if enc not in self.skipped_encodings:
                self.skipped_encodings.add(enc)
                print(f"{key}: {enc} payload of {len(payload)} bytes skipped: only JSON alarms are "
                      "decoded for now (protobuf decoding comes with proto/cyclomon/v1); set "
                      "alarm_encoding = \"json\" in the daemon", file=self.err)
            return False
        try:
            alarm = json.loads(payload.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as e:
            print(f"{key}: not valid JSON ({e}); skipped", file=self.err)
            return False
        if not isinstance(alarm, dict):
            print(f"{key}: a JSON {type(alarm).__name__}, not an object; skipped", file=self.err)
            return False
        missing = [k for k in ALARM_KEYS if k not in alarm]
        if missing:
            print(f"{key}: alarm without key(s) {', '.join(missing)}", file=self.err)
        if self.fmt == "json":
            line = json.dumps(alarm, separators=(",", ":"), ensure_ascii=False)
        else:
            line = text_line(alarm)
        print(line, file=self.out, flush=True)
        return True


def main(argv):
    args = parse_args(argv)
    try:
        import zenoh
    except ImportError:
        print("the Python package eclipse-zenoh is missing: pip install 'eclipse-zenoh~=1.10.0'",
              file=sys.stderr)
        return 1
    zenoh.init_log_from_env_or("error")
    key = f"{args.prefix}/{args.machine}/alarm"
    try:
        config = zenoh_config(zenoh, args)
    except Exception as e:  # zenoh raises ZError (an Exception) for a bad file or value
        print(f"bad Zenoh configuration: {e}", file=sys.stderr)
        return EX_USAGE
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    # The Zenoh callback only copies the sample into a bounded queue: the
    # printing happens on this thread, so a slow terminal never blocks Zenoh.
    samples = queue.Queue(maxsize=10000)
    dropped = [0]

    def on_sample(sample):
        try:
            samples.put_nowait((str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes()))
        except queue.Full:
            dropped[0] += 1

    try:
        session = zenoh.open(config)
    except Exception as e:
        where = args.connect or args.zenoh_config
        print(f"cannot open a Zenoh session to {where}: {e}", file=sys.stderr)
        return 1
    printer = AlarmPrinter(args.format)
    printed = 0
    deadline = time.monotonic() + args.timeout if args.timeout else None
    try:
        session.declare_subscriber(key, on_sample)
        print(f"listening on {key}", file=sys.stderr, flush=True)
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
                item = samples.get(timeout=wait)
            except queue.Empty:
                continue
            if printer.handle(*item):
                printed += 1
    finally:
        session.close()
    if dropped[0]:
        print(f"{dropped[0]} alarms dropped: output too slow", file=sys.stderr)
    if args.count is not None and printed < args.count:
        print(f"only {printed} of {args.count} alarms before the timeout", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
