#!/usr/bin/env python3
"""Check a program against the system-call and socket sandbox of its systemd unit.

Usage: sandbox_check.py --unit FILE.service --seconds S -- COMMAND [ARG...]

Runs COMMAND under strace for S seconds (then SIGINT), collects every system
call and every socket address family it used, and checks them against the
unit's SystemCallFilter= (allow lists, then ~deny lists, the sets expanded
with `systemd-analyze syscall-filter`) and RestrictAddressFamilies=. It sees
only what the program does in that time (start-up and idle), so it catches a
filter that breaks start-up, not every later code path.

Needs strace and systemd-analyze. Exits 0 if nothing used is filtered out,
1 otherwise (naming the calls and families), 64 on a usage error.
"""

import os
import re
import signal
import subprocess
import sys
import tempfile
import time


def unit_settings(path):
    allow, deny, families = set(), set(), set()
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line.startswith("SystemCallFilter="):
                value = line.split("=", 1)[1].split()
                if value and value[0].startswith("~"):
                    deny.update([value[0][1:]] + value[1:])
                else:
                    allow.update(value)
            elif line.startswith("RestrictAddressFamilies="):
                families.update(line.split("=", 1)[1].split())
    return allow, deny, families


def syscall_sets(analyze):
    out = subprocess.run([analyze, "syscall-filter"], capture_output=True, text=True, check=True).stdout
    sets, current = {}, None
    for line in out.splitlines():
        if line.startswith("@"):
            current = line.split()[0]
            sets[current] = []
        elif current and line.startswith("    ") and line.strip() and not line.strip().startswith("#"):
            sets[current].append(line.split()[0])
    return sets


def expand(names, sets):
    out, todo, seen = set(), list(names), set()
    while todo:
        name = todo.pop()
        if name.startswith("@"):
            if name not in seen:
                seen.add(name)
                todo.extend(sets.get(name, []))
        else:
            out.add(name)
    return out


def main(argv):
    if "--" not in argv:
        print(__doc__, file=sys.stderr)
        return 64
    split = argv.index("--")
    opts, command = argv[:split], argv[split + 1:]
    try:
        unit = opts[opts.index("--unit") + 1]
        seconds = float(opts[opts.index("--seconds") + 1])
    except (ValueError, IndexError):
        print(__doc__, file=sys.stderr)
        return 64
    analyze = os.environ.get("CYCLOMON_TEST_SYSTEMD_ANALYZE") or "systemd-analyze"
    allow_names, deny_names, families = unit_settings(unit)
    sets = syscall_sets(analyze)
    allowed = expand(allow_names, sets) - expand(deny_names, sets)
    with tempfile.TemporaryDirectory() as tmp:
        trace = os.path.join(tmp, "trace")
        log = open(os.path.join(tmp, "out"), "w")
        proc = subprocess.Popen(["strace", "-f", "-qq", "-o", trace, *command],
                                stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                start_new_session=True)
        time.sleep(seconds)
        if proc.poll() is not None:
            log.close()
            with open(os.path.join(tmp, "out")) as f:
                print(f"{command[0]} exited early with status {proc.returncode}:\n{f.read()[-2000:]}")
            return 1
        # The whole group: strace alone would detach and leave the program running.
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        log.close()
        used, used_families = set(), set()
        call = re.compile(r"^\d+\s+(?:<\.\.\. )?([a-z0-9_]+)[( ]")
        with open(trace) as f:
            for line in f:
                m = call.match(line)
                if m and m.group(1) not in ("resumed",):
                    used.add(m.group(1))
                fam = re.search(r"\bsocket\((AF_[A-Z0-9]+)", line)
                if fam:
                    used_families.add(fam.group(1))
    # The first execve is strace starting the program, before any filter.
    bad_calls = sorted(used - allowed - {"execve"})
    bad_families = sorted(used_families - families) if families else []
    print(f"{len(used)} system calls used, families {sorted(used_families)}")
    if bad_calls:
        print(f"filtered out by {unit}: {' '.join(bad_calls)}")
    if bad_families:
        print(f"address families refused by {unit}: {' '.join(bad_families)}")
    return 1 if bad_calls or bad_families else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
