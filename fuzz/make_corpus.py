#!/usr/bin/env python3
"""Writes the seed corpora of fuzz/corpus/<target>/ from real inputs.

Usage: fuzz/make_corpus.py CYCLOMON_BINARY   (run from the repository root)

The recordings come from `cyclomon simulate`; the protobuf batches carry the
simulated acceleration (encoded here by hand, per proto/cyclomon/v1/*.proto);
configs, drive and scenarios are the repository's own files.
"""
import os
import struct
import subprocess
import sys
import tempfile
import zlib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORPUS = os.path.join(ROOT, "fuzz", "corpus")


def put(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def varint(v):
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field(num, wire, payload):
    return varint(num << 3 | wire) + payload


def string(num, s):
    b = s.encode()
    return field(num, 2, varint(len(b)) + b)


def sample_batch(seq, rate, quantity, values):
    packed = b"".join(struct.pack("<f", v) for v in values)
    return (string(1, "s1") + field(2, 0, varint(seq)) + field(3, 0, varint(seq * 10**9))
            + field(4, 1, struct.pack("<d", rate)) + field(5, 0, varint(quantity))
            + field(6, 2, varint(len(packed)) + packed))


def pulse_batch(seq, rate, count, ppr, idx):
    packed = b"".join(varint(i) for i in idx)
    return (string(1, "t1") + field(2, 0, varint(seq)) + field(3, 0, varint(seq * 10**9))
            + field(4, 1, struct.pack("<d", rate)) + field(5, 0, varint(count))
            + field(6, 0, varint(ppr)) + field(7, 2, varint(len(packed)) + packed))


def mat_element(ty, data):
    pad = (-len(data)) % 8
    return struct.pack("<II", ty, len(data)) + data + b"\0" * pad


def mat_array(name, cls, dims, ty, data):
    """A level-5 miMATRIX: flags (class), dimensions, name, real part of storage type ty."""
    body = (mat_element(6, struct.pack("<II", cls, 0))
            + mat_element(5, struct.pack(f"<{len(dims)}i", *dims))
            + mat_element(1, name.encode()) + mat_element(ty, data))
    return mat_element(14, body)


def compressed(element):
    z = zlib.compress(element)
    return struct.pack("<II", 15, len(z)) + z


def mat_file(elements):
    text = b"MATLAB 5.0 MAT-file, fuzz seed".ljust(116, b" ")
    return text + b"\0" * 8 + struct.pack("<H", 0x0100) + b"IM" + b"".join(elements)


def main():
    exe = sys.argv[1]
    with tempfile.TemporaryDirectory() as tmp:
        def sim(name, *args):
            p = os.path.join(tmp, name)
            subprocess.run([exe, "simulate", "--snr-db", "20", "--quiet", *args, "--out", p],
                           check=True)
            with open(p, "rb") as f:
                return f.read()
        put("wav", "simulated.wav", sim("s.wav", "--samples", "300"))
        put("wav", "simulated-two-faults.wav",
            sim("f.wav", "--samples", "200", "--fault", "housing_pin:discs=3:severity=0.5"))
        put("mat", "simulated.mat", sim("s.mat", "--samples", "200"))
        csv = sim("s.csv", "--samples", "60")
        put("csv", "simulated.csv", csv)
        rows = [l.split(",") for l in sim("b.csv", "--samples", "256").decode().splitlines()[1:]]
    accel = [float(r[1]) for r in rows]
    angle = [float(r[2]) for r in rows]
    # 16-bit PCM, two channels, no channel names (needs --channels: odd first byte).
    pcm = b"".join(struct.pack("<hh", int(a * 3000), int(b * 5000)) for a, b in zip(accel, angle))
    fmt = struct.pack("<HHIIHH", 1, 2, 20000, 80000, 4, 16)
    wav16 = (b"RIFF" + struct.pack("<I", 36 + len(pcm)) + b"WAVEfmt " + struct.pack("<I", 16)
             + fmt + b"data" + struct.pack("<I", len(pcm)) + pcm)
    put("wav", "pcm16-two-channels.wav", b"\x01\x00" + wav16)
    # The attacker's file: 8-bit mono PCM whose data chunk claims 0xFFFFFFF0 bytes.
    body = bytes(i % 251 for i in range(3000))
    fmt8 = struct.pack("<HHIIHH", 1, 1, 8000, 8000, 1, 8)
    put("wav", "huge-data-chunk-8bit.wav",
        b"\x01\x00RIFF" + struct.pack("<I", 0xFFFFFFF0) + b"WAVEfmt " + struct.pack("<I", 16)
        + fmt8 + b"data" + struct.pack("<I", 0xFFFFFFF0) + body)

    # MATLAB's own shapes: a double stored as uint8, a compressed int16 encoder, a time
    # vector in ms (map 2 of the target), and a compressed variable whose dimensions claim
    # far more than it inflates to.
    put("mat", "matlab-compressed.mat", b"\x01\x01" + mat_file([
        mat_array("Data1", 6, [len(accel), 1], 2, bytes(int(abs(a) * 40) % 256 for a in accel)),
        compressed(mat_array("Enc", 10, [1, len(angle)], 3,
                             b"".join(struct.pack("<h", int(a * 600) % 4096) for a in angle))),
    ]))
    put("mat", "time-ms.mat", b"\x01\x02" + mat_file([
        mat_array("accel_m_s2", 6, [len(accel), 1], 9, struct.pack(f"<{len(accel)}d", *accel)),
        mat_array("t", 6, [len(accel), 1], 9,
                  struct.pack(f"<{len(accel)}d", *[k * 0.05 for k in range(len(accel))])),
    ]))
    put("mat", "huge-dims-compressed.mat", mat_file([
        compressed(mat_array("x", 6, [0x7FFFFFFF, 1], 9, struct.pack("<4d", 1, 2, 3, 4))),
        mat_array("fs", 6, [1, 1], 9, struct.pack("<d", 1000.0)),
    ]))

    put("ingest", "accel-a1.pb", b"\x00" + sample_batch(1, 20000.0, 1, accel))
    put("ingest", "angle.pb", b"\x02" + sample_batch(1, 20000.0, 0, angle))
    put("ingest", "torque.pb", b"\x03" + sample_batch(1, 20000.0, 2, [9.0] * 64))
    put("ingest", "tacho.pb", b"\x04" + pulse_batch(1, 20000.0, 256, 1, [3, 120, 250]))

    ack = string(1, "drive1") + string(2, "housing_pin") + string(3, "operator") \
        + string(4, "checked") + field(5, 0, varint(1_700_000_000 * 10**9))
    put("ack", "protobuf.pb", b"\x00" + ack)
    put("ack", "json.json", b"\x01" + b'{"indicator": "housing_pin", "operator": "op"}')
    put("ack", "empty-json.json", b"\x02{}")

    def repo(p):
        with open(os.path.join(ROOT, p), "rb") as f:
            return f.read()
    # The configuration without its comments: every key and value, a fifth of the bytes
    # (the loader's cost per input is its TOML parse; fuzzing comments finds nothing).
    def keys_only(text):
        return b"\n".join(l for l in text.splitlines()
                           if l.strip() and not l.lstrip().startswith(b"#")) + b"\n"
    put("config", "cyclomon.toml", keys_only(repo("configs/cyclomon.toml"))
        + b"\x00ANALYSIS__OVERLAP=0.25\nZENOH__LISTEN=tcp/127.0.0.1:7447,tcp/[::1]:7447\n")
    put("config", "machine.toml",
        b'[machines.m1]\ndrive = "fca25g29"\naccel_channels = ["a1", "a2"]\n'
        b'torque_nm = 20\nspeed_min_hz = 1\nspeed_max_hz = 50\n'
        b'\x00ALARMS__LATCHING=true\nMACHINES__M1__TORQUE_NM=x\n')
    put("config", "types.toml",
        b'[analysis]\nrevs_per_block = 87.5\nwindow = 3\n[thresholds]\nalert = "3 dB"\n'
        b'danger = 2.0\n[zenoh]\nlisten = "tcp/0.0.0.0:7447"\n\x00INGEST__MAX_BATCH_SAMPLES=1e3\n')
    put("drive", "fca25g29.toml", repo("configs/drives/fca25g29.toml"))
    put("scenario", "table2.toml", repo("configs/scenarios/table2.toml"))
    put("scenario", "table3.toml", repo("configs/scenarios/table3.toml"))
    put("scenario", "profile-csv.toml",
        b'[profile]\nkind = "csv"\nfile = "speed.csv"\n\x00time_s,speed_hz\n0,4\n5,6\n10,4\n')


main()
