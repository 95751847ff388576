#!/usr/bin/env python3
"""Compare `cyclomon analyze` with the open Python package rota-order (GPL; used
as a black box only, through its public API) on the same inputs.

Both get the same synthetic record: tones of known peak amplitude at known
orders under a 2:1 speed ramp, plus one tone above the angular Nyquist.
rota-order resamples (rota.angle.angular_resample, speed in rpm from the exact
profile); its angle-domain signal is cut into blocks of R whole revolutions and
analysed with the same Hann RMS spectrum cyclomon uses, so the comparison is of
the order tracking itself. cyclomon reads the CSV (encoder angle) and runs its
whole pipeline. Errors are in dB against the analytic RMS value A/sqrt(2).

Usage: python3 benches/compare_rota_order.py [path/to/cyclomon]
Needs numpy, scipy and rota-order (pip install rota-order).
"""
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import rota.angle

FS = 20_000.0
K, R = 256, 4
F0, F1, DUR = 3.0, 6.0, 12.0
TONES = [(10.0, 1.0), (60.0, 0.7), (102.0, 0.4)]  # (order, peak); 102 = 40 % of K
ALIAS = (166.0, 1.0)  # above K/2 = 128: must vanish


def record():
    t = np.arange(int(DUR * FS)) / FS
    theta = 2 * np.pi * (F0 * t + 0.5 * (F1 - F0) / DUR * t * t)
    x = sum(a * np.sin(o * theta + o) for o, a in TONES + [ALIAS])
    rpm = 60.0 * (F0 + (F1 - F0) / DUR * t)
    return t, theta, x, rpm


def hann_rms_blocks(y):
    n = K * R
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)
    out = []
    for b in range(len(y) // n):
        seg = y[b * n:(b + 1) * n]
        a = np.abs(np.fft.rfft(seg * w)) * math.sqrt(2) / w.sum()
        out.append(a)
    return np.sqrt(np.mean(np.square(out), axis=0))


def report(name, amp, seconds):
    errs = [20 * math.log10(amp[int(round(o * R))] / (a / math.sqrt(2))) for o, a in TONES]
    ref = TONES[0][1] / math.sqrt(2)
    mask = np.ones(len(amp), bool)
    for o, _ in TONES:
        b = int(round(o * R))
        mask[max(b - 2, 0):b + 3] = False
    mask[:3] = False
    band = int(0.4 * K * R) + 1
    worst_spur = 20 * math.log10(np.max(amp[:band][mask[:band]]) / ref)
    print(f"{name:12s} errors at orders {[o for o, _ in TONES]}: "
          f"{', '.join(f'{e:+.4f}' for e in errs)} dB; "
          f"largest spur below 0.4K (incl. alias of order {ALIAS[0]}): {worst_spur:.1f} dB; "
          f"{seconds:.3f} s")


def main():
    exe = sys.argv[1] if len(sys.argv) > 1 else os.path.join("target", "release", "cyclomon")
    t, theta, x, rpm = record()

    t0 = time.perf_counter()
    sig = rota.angle.angular_resample(x, FS, rpm, samples_per_rev=K)
    rev = np.asarray(sig.rev)
    # Start at the first whole revolution, like cyclomon's blocks.
    first = int(np.searchsorted(rev, math.ceil(rev[0] + 1.0 - 1e-9)))
    amp_rota = hann_rms_blocks(np.asarray(sig.x)[first:])
    report("rota-order", amp_rota, time.perf_counter() - t0)

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "rec.csv")
        with open(path, "w") as f:
            f.write("time_s,accel_m_s2,angle_rad\n")
            np.savetxt(f, np.column_stack([t, x, np.mod(theta, 2 * np.pi)]),
                       delimiter=",", fmt="%.17g")
        t0 = time.perf_counter()
        out = subprocess.run([exe, "analyze", "--input", path, "--json",
                              "--samples-per-rev", str(K), "--revs-per-block", str(R)],
                             check=True, capture_output=True, text=True).stdout
        seconds = time.perf_counter() - t0
    amp = np.array(json.loads(out)["order_spectrum"]["amplitude_rms"], float)
    report("cyclomon", amp, seconds)


if __name__ == "__main__":
    main()
