#!/usr/bin/env python3
"""Check the Grafana dashboard and the Prometheus rules against the metric contract.

Usage: check_dashboard.py DASHBOARD.json RULES.yml [--promtool PATH]

* the dashboard is valid JSON with the fields Grafana needs to import it (uid,
  title, schemaVersion, panels with unique ids and a grid position inside the
  24-column grid, a `machine` template variable);
* every panel query and every rule uses only metric names of the contract
  (docs/reference.md §8), and the panels that the
  operations issue asks for are there;
* every panel query that can be filtered by machine uses `$machine`;
* with --promtool, every panel query is valid PromQL: the queries (Grafana
  variables replaced) are written as recording rules and `promtool check rules`
  parses them.

Exits 0 when all holds, 1 with one line per problem otherwise. Standard
library only (the rules file is scanned as text, not parsed as YAML).
"""

import json
import os
import re
import subprocess
import sys
import tempfile

# docs/reference.md §8 (with cyclomon_processing_load_ratio, issue 5: processing
# load per machine, cyclomon_calibration_failures_total, the alert on failed
# calibrations, and the daemon's batches received, time jumps and alarms
# published). Histograms expose _bucket, _sum and _count.
METRICS = {
    "cyclomon_build_info": set(),
    "cyclomon_samples_received_total": {"machine"},
    "cyclomon_batches_rejected_total": {"machine"},
    "cyclomon_sequence_gaps_total": {"machine"},
    "cyclomon_queue_dropped_total": {"machine"},
    "cyclomon_shaft_speed_hertz": {"machine"},
    "cyclomon_indicator_value": {"machine"},
    "cyclomon_indicator_threshold": {"machine"},
    "cyclomon_alarm_level": {"machine"},
    "cyclomon_machine_state": {"machine"},
    "cyclomon_blocks_processed_total": {"machine"},
    "cyclomon_block_processing_seconds": {"machine"},
    "cyclomon_alarm_publish_latency_seconds": set(),
    "cyclomon_calibrations_total": {"machine"},
    "cyclomon_calibration_failures_total": {"machine"},
    "cyclomon_efficiency_ratio": {"machine"},
    "cyclomon_processing_load_ratio": {"machine"},
    "cyclomon_batches_received_total": {"machine"},
    "cyclomon_time_jumps_total": {"machine"},
    "cyclomon_alarms_published_total": {"machine"},
}
HISTOGRAM_SUFFIXES = ("_bucket", "_sum", "_count")

# What the dashboard must show (issue 5 item 3).
REQUIRED_ON_DASHBOARD = [
    "cyclomon_indicator_value",
    "cyclomon_indicator_threshold",
    "cyclomon_shaft_speed_hertz",
    "cyclomon_alarm_level",
    "cyclomon_machine_state",
    "cyclomon_processing_load_ratio",
    "cyclomon_queue_dropped_total",
    "cyclomon_batches_rejected_total",
]
# What the alert rules must watch.
REQUIRED_IN_RULES = [
    "cyclomon_alarm_level",
    "cyclomon_machine_state",
    "cyclomon_blocks_processed_total",
    "cyclomon_queue_dropped_total",
    "cyclomon_batches_rejected_total",
    "cyclomon_calibration_failures_total",
]

METRIC_RE = re.compile(r"\bcyclomon_[a-z0-9_]+")


def base_metric(name):
    if name in METRICS:
        return name
    for suffix in HISTOGRAM_SUFFIXES:
        if name.endswith(suffix) and name[: -len(suffix)] in METRICS:
            return name[: -len(suffix)]
    return None


def walk_panels(panels):
    for panel in panels:
        yield panel
        yield from walk_panels(panel.get("panels", []))


def check_dashboard(path, problems):
    try:
        with open(path, encoding="utf-8") as f:
            dash = json.load(f)
    except (OSError, ValueError) as e:
        problems.append(f"{path}: not valid JSON: {e}")
        return [], set()
    for key, kind in [("uid", str), ("title", str), ("schemaVersion", int), ("panels", list)]:
        if not isinstance(dash.get(key), kind):
            problems.append(f"{path}: top-level `{key}` missing or not a {kind.__name__}")
    variables = {v.get("name"): v for v in dash.get("templating", {}).get("list", [])}
    machine = variables.get("machine")
    if machine is None:
        problems.append(f"{path}: no `machine` template variable")
    elif machine.get("type") != "query" or "machine" not in json.dumps(machine.get("query")):
        problems.append(f"{path}: the `machine` variable must be a query over the machine label")
    ids, exprs, used = set(), [], set()
    for panel in walk_panels(dash.get("panels", [])):
        where = f"{path}: panel {panel.get('id')!r} ({panel.get('title')!r})"
        for key in ("id", "type", "title", "gridPos"):
            if key not in panel:
                problems.append(f"{where}: no `{key}`")
        if panel.get("id") in ids:
            problems.append(f"{where}: duplicate id")
        ids.add(panel.get("id"))
        grid = panel.get("gridPos", {})
        if not all(isinstance(grid.get(k), int) for k in ("h", "w", "x", "y")):
            problems.append(f"{where}: gridPos needs integer h, w, x, y")
        elif grid["x"] < 0 or grid["w"] < 1 or grid["x"] + grid["w"] > 24:
            problems.append(f"{where}: gridPos outside the 24-column grid")
        if panel.get("type") == "row":
            continue
        targets = panel.get("targets", [])
        if not targets:
            problems.append(f"{where}: no query")
        for target in targets:
            expr = target.get("expr", "")
            if not expr:
                problems.append(f"{where}: target {target.get('refId')!r} has no expr")
                continue
            exprs.append((where, expr))
    for annotation in dash.get("annotations", {}).get("list", []):
        if annotation.get("expr"):
            exprs.append((f"{path}: annotation {annotation.get('name')!r}", annotation["expr"]))
    for where, expr in exprs:
        for name in METRIC_RE.findall(expr):
            base = base_metric(name)
            if base is None:
                problems.append(f"{where}: unknown metric {name} (not in docs/reference.md §8)")
                continue
            used.add(base)
            if "machine" in METRICS[base] and "$machine" not in expr:
                problems.append(f"{where}: query on {name} ignores the $machine variable")
    for name in REQUIRED_ON_DASHBOARD:
        if name not in used:
            problems.append(f"{path}: no panel shows {name}")
    return exprs, used


def check_rules(path, problems):
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        problems.append(f"{path}: {e}")
        return
    used = set()
    for lineno, line in enumerate(text.splitlines(), 1):
        code = line.split("#", 1)[0]
        for name in METRIC_RE.findall(code):
            base = base_metric(name)
            if base is None:
                problems.append(f"{path}:{lineno}: unknown metric {name} (not in docs/reference.md §8)")
            else:
                used.add(base)
    for name in REQUIRED_IN_RULES:
        if name not in used:
            problems.append(f"{path}: no rule watches {name}")


def check_promql(exprs, promtool, problems):
    lines = ["groups:", "  - name: dashboard-queries", "    rules:"]
    for i, (_, expr) in enumerate(exprs):
        concrete = (
            expr.replace("$__rate_interval", "5m").replace("$machine", ".+")
        )
        lines.append(f"      - record: dashboard:query_{i}")
        lines.append(f"        expr: {json.dumps(concrete)}")
    with tempfile.TemporaryDirectory() as tmp:
        rules = os.path.join(tmp, "dashboard-queries.yml")
        with open(rules, "w", encoding="utf-8") as f:
            f.write("\n".join(lines) + "\n")
        result = subprocess.run([promtool, "check", "rules", rules], capture_output=True, text=True)
        if result.returncode != 0:
            problems.append("dashboard queries are not valid PromQL:\n" + result.stdout + result.stderr)


def main(argv):
    args = argv[1:]
    promtool = None
    if "--promtool" in args:
        i = args.index("--promtool")
        if i + 1 >= len(args):
            print(__doc__, file=sys.stderr)
            return 64
        promtool = args[i + 1]
        del args[i : i + 2]
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        return 64
    dashboard, rules = args
    problems = []
    exprs, _ = check_dashboard(dashboard, problems)
    check_rules(rules, problems)
    if promtool and exprs:
        check_promql(exprs, promtool, problems)
    for problem in problems:
        print(problem)
    if problems:
        return 1
    print(f"dashboard and rules ok: {len(exprs)} queries checked")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
