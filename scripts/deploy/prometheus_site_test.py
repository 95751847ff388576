#!/usr/bin/env python3
"""Run the real Prometheus with deploy/prometheus/ against a stand-in exporter.

Usage: prometheus_site_test.py --prometheus PATH --config prometheus.yml

A small HTTP server on a free loopback port serves /metrics in the text
format with cyclomon's metric names (docs/reference.md §8): machine m1 at danger on
indicator housing_pin, machine m2 ok. Prometheus runs with a copy of the
shipped config (same rule files, same job; only the target port, the
intervals and the storage path changed for the test) and is queried over its
HTTP API until:

1. the cyclomon target is up and scraped;
2. every rule group loaded and evaluates without error;
3. CyclomonIndicatorDanger and CyclomonIndicatorAlert fire for m1/housing_pin,
   and nothing fires for m2.

Every wait is bounded, the processes are stopped, loopback only. Prints one
line per check and a closing "N passed, N failed" line.
"""

import argparse
import http.server
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request

METRICS = """\
# HELP cyclomon_build_info Build information.
# TYPE cyclomon_build_info gauge
cyclomon_build_info{version="0.1.0"} 1
# HELP cyclomon_alarm_level Alarm level per indicator: 0 ok, 1 alert, 2 danger.
# TYPE cyclomon_alarm_level gauge
cyclomon_alarm_level{machine="m1",indicator="housing_pin"} 2
cyclomon_alarm_level{machine="m2",indicator="housing_pin"} 0
# HELP cyclomon_machine_state 1 for the current state of the machine.
# TYPE cyclomon_machine_state gauge
cyclomon_machine_state{machine="m1",state="ok"} 1
cyclomon_machine_state{machine="m1",state="not_ok"} 0
cyclomon_machine_state{machine="m2",state="ok"} 1
cyclomon_machine_state{machine="m2",state="not_ok"} 0
# HELP cyclomon_blocks_processed_total Analysis blocks processed.
# TYPE cyclomon_blocks_processed_total counter
cyclomon_blocks_processed_total{machine="m1"} {blocks}
cyclomon_blocks_processed_total{machine="m2"} {blocks}
# HELP cyclomon_processing_load_ratio Time spent per block divided by the machine time between block ends.
# TYPE cyclomon_processing_load_ratio gauge
cyclomon_processing_load_ratio{machine="m1"} 0.1
cyclomon_processing_load_ratio{machine="m2"} 0.1
"""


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
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def exporter(port):
    started = time.monotonic()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            if self.path != "/metrics":
                self.send_error(404)
                return
            # A counter that grows, as the daemon's does while it processes.
            body = METRICS.replace("{blocks}", str(int((time.monotonic() - started) * 10))).encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/plain; version=0.0.4")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def api(port, path, **params):
    url = f"http://127.0.0.1:{port}/api/v1/{path}"
    if params:
        url += "?" + urllib.parse.urlencode(params)
    with urllib.request.urlopen(url, timeout=2) as response:
        return json.load(response)


def wait_for(predicate, limit):
    """Call predicate every 0.5 s until it returns a true value or `limit` s pass."""
    deadline = time.monotonic() + limit
    last = None
    while time.monotonic() < deadline:
        try:
            last = predicate()
        except (OSError, ValueError, KeyError):
            last = None
        if last:
            return last
        time.sleep(0.5)
    return last


def test_config(config_path, exporter_port):
    """The shipped config with only the target port and the intervals changed."""
    with open(config_path) as f:
        text = f.read()
    changed, n = re.subn(r"127\.0\.0\.1:9464", f"127.0.0.1:{exporter_port}", text)
    if n != 1:
        raise SystemExit(f"{config_path}: expected one target 127.0.0.1:9464, found {n}")
    changed = re.sub(r"(scrape_interval|evaluation_interval): 5s", r"\1: 1s", changed)
    changed = re.sub(r"scrape_timeout: 4s", "scrape_timeout: 1s", changed)
    return changed


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prometheus", required=True)
    parser.add_argument("--config", required=True)
    args = parser.parse_args()
    r = Results()
    config_dir = os.path.dirname(os.path.abspath(args.config))
    with tempfile.TemporaryDirectory() as tmp:
        exporter_port, prom_port = free_port(), free_port()
        server = exporter(exporter_port)
        # The copy sits beside copies of the rule files so relative paths hold.
        for name in os.listdir(config_dir):
            if name.endswith(".yml") and name != os.path.basename(args.config):
                shutil.copy(os.path.join(config_dir, name), tmp)
        config = os.path.join(tmp, "prometheus.yml")
        with open(config, "w") as f:
            f.write(test_config(args.config, exporter_port))
        log = open(os.path.join(tmp, "prometheus.log"), "w")
        proc = subprocess.Popen(
            [args.prometheus, f"--config.file={config}", f"--storage.tsdb.path={tmp}/data",
             f"--web.listen-address=127.0.0.1:{prom_port}", "--log.level=warn"],
            stdin=subprocess.DEVNULL, stdout=log, stderr=log)
        try:
            ready = wait_for(lambda: urllib.request.urlopen(
                f"http://127.0.0.1:{prom_port}/-/ready", timeout=2).status == 200, 30)
            r.check(ready, f"prometheus starts with the shipped config on 127.0.0.1:{prom_port}")
            targets = wait_for(lambda: [t for t in api(prom_port, "targets")["data"]["activeTargets"]
                                        if t["labels"].get("job") == "cyclomon" and t["health"] == "up"], 20)
            r.check(bool(targets), "the cyclomon target is scraped and up", repr(targets))

            def groups_evaluated():
                groups = api(prom_port, "rules")["data"]["groups"]
                rules = [rule for g in groups for rule in g["rules"]]
                if rules and all(rule.get("health") == "ok" for rule in rules):
                    return groups
                return None
            groups = wait_for(groups_evaluated, 20)
            r.check(bool(groups) and {g["name"] for g in groups} == {"cyclomon-condition", "cyclomon-health"},
                    "both rule groups loaded and evaluate without error",
                    repr([(g["name"], [(x["name"], x.get("health"), x.get("lastError")) for x in g["rules"]])
                          for g in groups or []]))

            def firing():
                result = api(prom_port, "query", query='ALERTS{alertstate="firing"}')["data"]["result"]
                names = {(a["metric"]["alertname"], a["metric"].get("machine")) for a in result}
                want = {("CyclomonIndicatorDanger", "m1"), ("CyclomonIndicatorAlert", "m1")}
                return names if want <= names else None
            names = wait_for(firing, 20)
            r.check(bool(names), "CyclomonIndicatorDanger and CyclomonIndicatorAlert fire for m1", repr(names))
            r.check(bool(names) and all(machine != "m2" for _, machine in names),
                    "nothing fires for the healthy machine m2", repr(names))
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)
            server.shutdown()
            log.close()
        if r.failed:
            with open(os.path.join(tmp, "prometheus.log")) as f:
                print("prometheus log (tail):\n" + f.read()[-3000:])
    print(f"{r.passed} passed, {r.failed} failed")
    return 1 if r.failed else 0


if __name__ == "__main__":
    sys.exit(main())
