#!/usr/bin/env python3
"""Writes the 60 s, 20 kHz recording used to time `cyclomon analyze` as a whole
process (1.2 M CSV rows): speed 4 Hz rising by 0.01 Hz/s, tones at orders 60, 180
and 30/29, a wrapped encoder angle and a once-per-revolution tacho.

Usage: python3 benches/make_recording.py rec60.csv
       time cyclomon analyze --input rec60.csv --json > /dev/null
"""
import math
import sys

FS = 20_000.0
N = 1_200_000


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else "rec60.csv"
    rows = ["time_s,accel_m_s2,angle_rad,tacho_v\n"]
    for i in range(N):
        t = i / FS
        th = 2 * math.pi * (4 * t + 0.5 * 0.01 * t * t)
        a = 0.5 * math.sin(60 * th) + 0.2 * math.sin(180 * th + 1) + 0.05 * math.sin(th * 30 / 29)
        tacho = 5.0 if math.sin(th) > 0 else 0.0
        rows.append(f"{t:.6f},{a:.9g},{th % (2 * math.pi):.9f},{tacho}\n")
    with open(path, "w") as f:
        f.write("".join(rows))


if __name__ == "__main__":
    main()
