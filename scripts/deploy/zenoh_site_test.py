#!/usr/bin/env python3
"""Test deploy/zenoh/zenohd.json5 and deploy/clients/cyclomon_alarms.py with real Zenoh.

Usage: zenoh_site_test.py --config ZENOHD.json5 --client CLIENT.py [--zenohd PATH]

First, without a router: the alarm client against a plain Zenoh peer on
loopback (the daemon's default set-up), and its formatting on its own.

Starts a router with the site config on a free loopback port (the real
`zenohd` with --zenohd, otherwise a router opened by the Python eclipse-zenoh
package with the same file), with a throw-away user/password file, and checks:

1. the router listens where told, on loopback only;
2. access control: a sensor's put on a sensor key reaches the daemon; a
   sensor's put on an alarm key, an observer's put on a sensor key and a
   sensor's queryable on a status key are all dropped; the daemon's alarm puts,
   status replies and liveliness token reach the observer;
3. a client with a wrong password gets nothing;
4. the alarm client (run as a separate process, observer credentials) prints
   the daemon's JSON alarms as JSON lines with the keys of docs/reference.md §6, skips
   a malformed protobuf payload with a note on stderr, and never prints the
   forged alarm. (Real protobuf alarms, encoded by cyclomon itself, are checked
   by the Rust test tests/client_python.rs.)

Every wait is bounded; every process started is stopped. Prints one line per
check and a closing "N passed, N failed" line; exits 1 if any check failed.
"""

import argparse
import importlib.util
import io
import json
import os
import queue
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time

import zenoh

USERS = {"sensor-drive1": "sensor-secret", "cyclomon": "daemon-secret", "observer": "observer-secret"}
WAIT = 5.0  # seconds for anything that should arrive
QUIET = 1.0  # seconds during which something must not arrive

PYTHON_ROUTER = textwrap.dedent(
    """
    import sys, time, zenoh
    zenoh.init_log_from_env_or("error")
    config = zenoh.Config.from_file(sys.argv[1])
    for override in sys.argv[2:]:
        key, value = override.split(":", 1)
        config.insert_json5(key, value)
    session = zenoh.open(config)
    print("router up", flush=True)
    try:
        sys.stdin.read()  # until the test closes stdin or stops us
    finally:
        session.close()
    """
)


class Results:
    def __init__(self):
        self.passed = 0
        self.failed = 0

    def check(self, ok, what, detail=""):
        if ok:
            self.passed += 1
            print(f"ok   {what}")
        else:
            self.failed += 1
            print(f"FAIL {what}{': ' + detail if detail else ''}")
        return ok


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port, proc, limit):
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.1)
    return False


def listening_addresses(port):
    """Local addresses with a TCP listener on `port`, from /proc/net/tcp{,6}."""
    found = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(name) as f:
                next(f)
                for line in f:
                    fields = line.split()
                    local, state = fields[1], fields[3]
                    addr, hexport = local.rsplit(":", 1)
                    if state == "0A" and int(hexport, 16) == port:
                        found.append(addr)
        except OSError:
            pass
    return found


def session_config(endpoint, user, password):
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return config


def collector(session, key):
    q = queue.Queue()
    sub = session.declare_subscriber(
        key, lambda s: q.put((str(s.key_expr), s.payload.to_bytes()))
    )
    return q, sub


def receive(q, limit):
    try:
        return q.get(timeout=limit)
    except queue.Empty:
        return None


def put_until_received(session, key, payload, q, limit=WAIT):
    """Put every 0.1 s until the subscriber queue gets it (subscriptions take a
    moment to reach the router); return the received item or None."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        session.put(key, payload)
        item = receive(q, 0.1)
        if item is not None:
            return item
    return None


def alarm(machine, indicator, level, previous, seq):
    return {
        "machine": machine, "indicator": indicator, "order": 29.0, "suspect": "housing_pin",
        "level": level, "previous_level": previous, "value": 0.5 + seq, "alert": 0.4,
        "danger": 0.8, "speed_hz": 25.0, "torque_nm": 10.0, "block_start_ns": 1_000_000 * seq,
        "block_end_ns": 1_000_000 * seq + 999, "calibration_id": f"cal-{seq}", "time_ns": 2_000_000 * seq,
    }


def start_router(args, config_path, users_path, port, tmp):
    overrides = {
        "listen/endpoints": json.dumps([f"tcp/127.0.0.1:{port}"]),
        "transport/auth/usrpwd/dictionary_file": json.dumps(users_path),
    }
    log = open(os.path.join(tmp, "router.log"), "w")
    if args.zenohd:
        cmd = [args.zenohd, "-c", config_path]
        for key, value in overrides.items():
            cmd += ["--cfg", f"{key}:{value}"]
        env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "warn"))
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env)
    else:
        cmd = [sys.executable, "-c", PYTHON_ROUTER, config_path]
        cmd += [f"{key}:{value}" for key, value in overrides.items()]
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=log, stderr=log)
    return proc, log


def stop(proc, grace=5.0):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=grace)


def test_acl(endpoint, r):
    sessions = []
    try:
        daemon = zenoh.open(session_config(endpoint, "cyclomon", USERS["cyclomon"]))
        sessions.append(daemon)
        sensor = zenoh.open(session_config(endpoint, "sensor-drive1", USERS["sensor-drive1"]))
        sessions.append(sensor)
        observer = zenoh.open(session_config(endpoint, "observer", USERS["observer"]))
        sessions.append(observer)

        accel_q, _ = collector(daemon, "cyclomon/drive1/accel/*")
        got = put_until_received(sensor, "cyclomon/drive1/accel/0", b"accel", accel_q)
        r.check(got is not None and got[0] == "cyclomon/drive1/accel/0",
                "sensor put on cyclomon/drive1/accel/0 reaches the daemon", repr(got))
        enc_q, _ = collector(daemon, "cyclomon/drive1/encoder")
        got = put_until_received(sensor, "cyclomon/drive1/encoder", b"enc", enc_q)
        r.check(got is not None, "sensor put on cyclomon/drive1/encoder reaches the daemon")

        alarm_q, _ = collector(observer, "cyclomon/*/alarm")
        got = put_until_received(daemon, "cyclomon/m1/alarm", b"daemon-alarm", alarm_q)
        r.check(got is not None and got[1] == b"daemon-alarm",
                "daemon put on cyclomon/m1/alarm reaches the observer", repr(got))
        # Drain repeats of the daemon's put, then a forged alarm must not arrive.
        while receive(alarm_q, 0.3) is not None:
            pass
        sensor.put("cyclomon/m1/alarm", b"forged")
        observer.put("cyclomon/drive1/accel/0", b"forged")
        forged = receive(alarm_q, QUIET)
        r.check(forged is None, "sensor put on cyclomon/m1/alarm is dropped by the router", repr(forged))
        while True:
            item = receive(accel_q, QUIET)
            if item is None or item[1] == b"forged":
                break
        r.check(item is None, "observer put on cyclomon/drive1/accel/0 is dropped by the router", repr(item))

        daemon.declare_queryable(
            "cyclomon/m1/status", lambda q: q.reply("cyclomon/m1/status", b'{"machine":"m1"}'))
        sensor.declare_queryable(
            "cyclomon/m2/status", lambda q: q.reply("cyclomon/m2/status", b"impostor"))
        replies = []
        deadline = time.monotonic() + WAIT
        while not replies and time.monotonic() < deadline:
            replies = [rep.ok.payload.to_bytes() for rep in observer.get("cyclomon/m1/status", timeout=1.0)
                       if rep.ok is not None]
        r.check(replies == [b'{"machine":"m1"}'], "observer's status query is answered by the daemon",
                repr(replies))
        impostor = [rep.ok.payload.to_bytes() for rep in observer.get("cyclomon/m2/status", timeout=1.0)
                    if rep.ok is not None]
        r.check(impostor == [], "a sensor's queryable on cyclomon/m2/status is never asked", repr(impostor))

        own = f"cyclomon/@daemon/test/{daemon.zid()}"
        token = daemon.liveliness().declare_token(own)
        alive = []
        deadline = time.monotonic() + WAIT
        while not alive and time.monotonic() < deadline:
            alive = [str(rep.ok.key_expr) for rep in observer.liveliness().get("cyclomon/@daemon/**", timeout=1.0)
                     if rep.ok is not None]
        r.check(alive == [own], "observer sees the daemon's liveliness token", repr(alive))
        token.undeclare()
    finally:
        for s in sessions:
            s.close()

    try:
        intruder = zenoh.open(session_config(endpoint, "observer", "wrong-password"))
    except Exception:
        r.check(True, "a client with a wrong password cannot open a session")
    else:
        try:
            q, _ = collector(intruder, "cyclomon/*/alarm")
            daemon = zenoh.open(session_config(endpoint, "cyclomon", USERS["cyclomon"]))
            try:
                got = put_until_received(daemon, "cyclomon/m1/alarm", b"x", q, limit=2.0)
            finally:
                daemon.close()
            r.check(got is None, "a client with a wrong password receives nothing", repr(got))
        finally:
            intruder.close()


def test_alarm_client(endpoint, client, r):
    env = dict(os.environ, CYCLOMON_ZENOH_PASSWORD=USERS["observer"])
    cmd = [sys.executable, client, "--connect", endpoint, "--user", "observer", "--machine", "*",
           "--count", "2", "--timeout", "20"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines, errors = queue.Queue(), []
    threading.Thread(target=lambda: [lines.put(l) for l in proc.stdout], daemon=True).start()
    listening = threading.Event()

    def read_err():
        for line in proc.stderr:
            errors.append(line.rstrip())
            if line.startswith("listening on"):
                listening.set()
    threading.Thread(target=read_err, daemon=True).start()
    daemon = zenoh.open(session_config(endpoint, "cyclomon", USERS["cyclomon"]))
    sensor = zenoh.open(session_config(endpoint, "sensor-drive1", USERS["sensor-drive1"]))
    # The stand-in daemon does what cyclomon does: a token naming its session, alarms naming
    # it, and its session id as the source info of each put (the client checks all three).
    token = daemon.liveliness().declare_token(f"cyclomon/@daemon/test/{daemon.zid()}")
    sent, printed = {}, []
    try:
        r.check(listening.wait(WAIT * 2), "alarm client subscribes", "; ".join(errors))
        seq = 0
        deadline = time.monotonic() + 15
        while len(printed) < 2 and time.monotonic() < deadline and proc.poll() is None:
            seq += 1
            daemon.put("cyclomon/m1/alarm", b"\x08\x01\x12\x02m1", encoding=zenoh.Encoding.APPLICATION_PROTOBUF)
            sensor.put("cyclomon/m1/alarm", json.dumps(alarm("m1", "forged", "danger", "ok", seq)),
                       encoding=zenoh.Encoding.APPLICATION_JSON)
            a = alarm(f"m{seq % 2 + 1}", "housing_pin", "alert", "ok", seq)
            a.update(instance="test", daemon_zid=str(daemon.zid()))
            sent[a["calibration_id"]] = dict(a, trust="daemon")
            daemon.put(f"cyclomon/{a['machine']}/alarm", json.dumps(a), encoding=zenoh.Encoding.APPLICATION_JSON,
                       source_info=zenoh.SourceInfo(daemon.id, seq))
            line = receive(lines, 0.2)
            if line is not None:
                printed.append(line)
        try:
            proc.wait(timeout=WAIT)
        except subprocess.TimeoutExpired:
            pass
        while (line := receive(lines, 0.2)) is not None:
            printed.append(line)
    finally:
        token.undeclare()
        daemon.close()
        sensor.close()
        stop(proc)
    r.check(proc.returncode == 0, "alarm client exits 0 after --count 2", f"rc {proc.returncode}; " + "; ".join(errors))
    r.check(len(printed) == 2, "alarm client printed exactly 2 lines", repr(printed))
    parsed = []
    for line in printed:
        try:
            parsed.append(json.loads(line))
        except ValueError:
            r.check(False, "alarm client prints JSON lines", repr(line))
    r.check(all(p == sent.get(p.get("calibration_id")) for p in parsed) and len(parsed) == len(printed),
            "each printed line is the daemon's alarm, keys and values unchanged", repr(parsed))
    r.check(all(p.get("indicator") != "forged" for p in parsed), "the sensor's forged alarm is not printed")
    r.check(any("protobuf" in e and "malformed" in e and "skipped" in e for e in errors),
            "a malformed protobuf alarm is skipped with a one-line note on stderr", "; ".join(errors))

    bad = subprocess.run([sys.executable, client, "--machine", "a/b"], capture_output=True, text=True, timeout=30)
    r.check(bad.returncode == 2 and "--machine" in bad.stderr, "alarm client refuses a bad --machine",
            f"rc {bad.returncode}: {bad.stderr.strip()}")


def test_alarm_printer(client, r):
    """The client's formatting, without a network."""
    spec = importlib.util.spec_from_file_location("cyclomon_alarms", client)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out, err = io.StringIO(), io.StringIO()
    printer = module.AlarmPrinter("text", out=out, err=err)
    a = alarm("m1", "housing_pin", "danger", "alert", 3)
    r.check(printer.handle("cyclomon/m1/alarm", "application/json", json.dumps(a).encode()),
            "text format prints a JSON alarm")
    line = out.getvalue().strip()
    r.check(line.startswith("m1 housing_pin (order 29): alert -> danger, value 3.5 (alert 0.4, danger 0.8)")
            and "calibration cal-3" in line, "text format says machine, indicator, levels, limits", line)
    printer.handle("cyclomon/m1/alarm", "application/json", b"{not json")
    printer.handle("cyclomon/m1/alarm", "application/json", b'{"machine": "m1"}')
    printer.handle("cyclomon/m1/alarm", "application/json", b"[1, 2]")
    notes = err.getvalue()
    r.check("not valid JSON" in notes and "without key(s) indicator, order" in notes and "not an object" in notes,
            "bad JSON, missing keys and a non-object are reported on stderr", notes)

    # --history with a daemon that answers in JSON (an array of alarm objects): printed
    # oldest first; the same alarm (machine, alarm_sequence) arriving live is not repeated.
    out, err = io.StringIO(), io.StringIO()
    printer = module.AlarmPrinter("json", out=out, err=err)
    history = [dict(alarm("m1", "housing_pin", "alert", "ok", k), alarm_sequence=k) for k in (1, 2)]
    n = printer.handle_history("cyclomon/m1/alarm/history", "application/json", json.dumps(history).encode())
    again = printer.handle("cyclomon/m1/alarm", "application/json", json.dumps(history[1]).encode())
    new = dict(alarm("m1", "housing_pin", "danger", "alert", 3), alarm_sequence=3)
    live = printer.handle("cyclomon/m1/alarm", "application/json", json.dumps(new).encode())
    printed = [json.loads(line) for line in out.getvalue().splitlines()]
    r.check(n == 2 and again == 0 and live == 1 and printed == history + [new],
            "a JSON history reply is printed and not repeated by the live alarms", repr(printed))


def test_client_against_peer(client, r):
    """The daemon's default: a Zenoh peer listening on loopback, no router, no
    credentials (as `cyclomon demo`). The client connects to it directly."""
    port = free_port()
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    peer = zenoh.open(config)
    # As the daemon does: a token naming its session, alarms naming it, its id as source info.
    token = peer.liveliness().declare_token(f"cyclomon/@daemon/default/{peer.zid()}")
    cmd = [sys.executable, client, "--connect", f"tcp/127.0.0.1:{port}", "--machine", "m7",
           "--format", "text", "--count", "1", "--timeout", "20"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 15
        seq = 0
        while proc.poll() is None and time.monotonic() < deadline:
            seq += 1
            for m, ind in (("m8", "mesh_1"), ("m7", "housing_pin")):
                a = dict(alarm(m, ind, "alert", "ok", seq), instance="default", daemon_zid=str(peer.zid()))
                peer.put(f"cyclomon/{m}/alarm", json.dumps(a), encoding=zenoh.Encoding.APPLICATION_JSON,
                         source_info=zenoh.SourceInfo(peer.id, seq))
            time.sleep(0.2)
        out, err = proc.communicate(timeout=WAIT)
    finally:
        stop(proc)
        token.undeclare()
        peer.close()
    lines = out.splitlines()
    r.check(proc.returncode == 0 and len(lines) == 1 and lines[0].startswith("m7 housing_pin"),
            "alarm client reads a peer like `cyclomon demo`, --machine m7 only, text format",
            f"rc {proc.returncode}, out {out!r}, err {err!r}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--client", required=True)
    parser.add_argument("--zenohd", help="path of zenohd; without it the router is opened from Python")
    args = parser.parse_args()
    # Quiet by default: the refused login of check 3 would log an error.
    zenoh.init_log_from_env_or("off")
    r = Results()
    test_alarm_printer(args.client, r)
    test_client_against_peer(args.client, r)
    with tempfile.TemporaryDirectory() as tmp:
        users_path = os.path.join(tmp, "users.txt")
        with open(users_path, "w") as f:
            f.write("".join(f"{u}:{p}\n" for u, p in USERS.items()))
        os.chmod(users_path, 0o600)
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        which = args.zenohd or "a Python eclipse-zenoh router"
        proc, log = start_router(args, os.path.abspath(args.config), users_path, port, tmp)
        try:
            up = wait_listening(port, proc, 20.0)
            if not r.check(up, f"{which} starts with {args.config} and listens on {endpoint}"):
                log.flush()
                with open(log.name) as f:
                    print(f.read()[-3000:])
            else:
                addrs = listening_addresses(port)
                loopback = {"0100007F", "00000000000000000000000001000000"}
                r.check(addrs and all(a in loopback for a in addrs),
                        "the router listens on loopback only", repr(addrs))
                test_acl(endpoint, r)
                test_alarm_client(endpoint, args.client, r)
                r.check(proc.poll() is None, "the router is still running after the tests")
        finally:
            stop(proc)
            log.close()
        if r.failed:
            with open(os.path.join(tmp, "router.log")) as f:
                print("router log (tail):\n" + f.read()[-3000:])
    print(f"{r.passed} passed, {r.failed} failed")
    return 1 if r.failed else 0


if __name__ == "__main__":
    sys.exit(main())
