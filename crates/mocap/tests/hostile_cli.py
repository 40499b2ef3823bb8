#!/usr/bin/env python3
"""Hostile-input and interruption census of the mocap commands (issue 14), run against a built
`xtask` binary, standard library only.  Not run by `cargo test` (the Rust property tests in
`fuzz.rs` and `crates/corpus/tests/hostile.rs` guard CI); this script measures the command line
the way a hostile user meets it, to count before/after figures.

    python3 crates/mocap/tests/hostile_cli.py --xtask target/debug/xtask [--seed 14] [--out DIR]

Every case runs under `ulimit -v` (4 GiB) and a 60 s timeout.  Outcomes:
  ok        exit 0 (a valid result)
  error     exit 1 and the message names the file (or the flag) and the offending value
  unclear   exit 1 but the message names neither the file nor the flag
  crash     a Rust panic (101), an abort (134, allocation failure), a kill (137) or a timeout
  partial   a temporary file left behind, or an earlier output replaced by a failing run
Interruption runs kill `head-motion --out --bvh` and `simulate` at random points (SIGKILL) and
count final paths that mix old and new results and temporaries left behind.  Prints a JSON
summary on stdout.
"""
import argparse
import json
import math
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "../../.."))
TENNIS = os.path.join(ROOT, "fixtures/mocap/kinematics_tennis_serve.c3d")
MEM_KB = 4 * 1024 * 1024
TIMEOUT = 60


# ----------------------------------------------------------------------------- file makers
def c3d_bytes(frames=120, rate=100.0, labels=("LF", "RF", "LB", "RB"), extra=None, frames_param=None,
              header_last=None, used=None, header_points=None, scale=-1.0, header_scale=None,
              data_start=None, header_start=None, long_frames=None):
    """A small Intel float C3D of a head turning slowly; fields overridable to disagree."""
    n = len(labels)
    local = [(90, 40, 0), (90, -40, 0), (-90, 45, 10), (-90, -45, 10)]
    recs = []

    def rec(name, gid, body):
        recs.append((name, gid, body))

    rec("POINT", -1, b"")
    i16 = lambda v: struct.pack("<H", v & 0xFFFF)
    f32 = lambda v: struct.pack("<f", v)
    rec("USED", 1, bytes([2, 0]) + i16(n if used is None else used))
    rec("SCALE", 1, bytes([4, 0]) + f32(scale))
    rec("RATE", 1, bytes([4, 0]) + f32(rate))
    fp = frames if frames_param is None else frames_param
    rec("FRAMES", 1, bytes([2, 0]) + struct.pack("<H", fp & 0xFFFF))
    if long_frames is not None:
        rec("LONG_FRAMES", 1, bytes([4, 0]) + f32(long_frames))
    rec("UNITS", 1, bytes([0xFF, 1, 2]) + b"mm")
    w = max(len(l) for l in labels)
    rec("LABELS", 1, bytes([0xFF, 2, w, n]) + b"".join(l.ljust(w).encode() for l in labels))
    for name, body in (extra or []):
        rec(name, 1, body)
    rec("DATA_START", 1, bytes([2, 0]) + i16(0))
    size = 4 + sum(2 + len(nm) + 2 + len(bd) + 1 for nm, _, bd in recs)
    nblocks = (size + 511) // 512
    ds = 2 + nblocks
    recs[-1] = ("DATA_START", 1, bytes([2, 0]) + i16(ds if data_start is None else data_start))
    p = bytearray([1, 80, nblocks, 84])
    for k, (nm, gid, bd) in enumerate(recs):
        p += bytes([len(nm), gid & 0xFF]) + nm.encode()
        nxt = 0 if k + 1 == len(recs) else 2 + len(bd) + 1
        p += struct.pack("<h", nxt) + bd + b"\x00"
    p += b"\x00" * (nblocks * 512 - len(p))
    h = bytearray([2, 80])
    h += struct.pack("<HHHHH", n if header_points is None else header_points, 0, 1,
                     (frames if header_last is None else header_last) & 0xFFFF, 0)
    h += f32(scale if header_scale is None else header_scale)
    h += struct.pack("<HH", ds if header_start is None else header_start, 0) + f32(rate)
    h += b"\x00" * (512 - len(h))
    d = bytearray()
    for t in range(frames):
        a = math.radians(0.2 * t)
        for m in range(n):
            x, y, z = local[m % 4]
            d += struct.pack("<4f", x * math.cos(a) - y * math.sin(a), x * math.sin(a) + y * math.cos(a),
                             z + 1500.0, 0.0)
    d += b"\x00" * ((-len(d)) % 512)
    return bytes(h + p + d)


CSV = ("Format Version,1.23,Take Name,t,Capture Frame Rate,{rate},Export Frame Rate,{rate},"
       "Rotation Type,Quaternion,Length Units,Millimeters,Coordinate Space,Global\n\n"
       ",Type,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker\n"
       ",Name,S:LF,S:LF,S:LF,S:RF,S:RF,S:RF,S:LB,S:LB,S:LB,S:RB,S:RB,S:RB\n"
       ",ID,1,1,1,2,2,2,3,3,3,4,4,4\n"
       ",,Position,Position,Position,Position,Position,Position,Position,Position,Position,Position,"
       "Position,Position\n"
       "Frame,Time (Seconds),X,Y,Z,X,Y,Z,X,Y,Z,X,Y,Z\n")

TRC = ("PathFileType\t4\t(X/Y/Z)\tx.trc\n"
       "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
       "{rate}\t{rate}\t{frames}\t{markers}\tmm\t{rate}\t1\t{frames}\n"
       "Frame#\tTime\tLF\t\t\tRF\t\t\tLB\t\t\tRB\t\t\n"
       "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\tX3\tY3\tZ3\tX4\tY4\tZ4\n\n")


def head_rows(frames, rate):
    local = [(90, 40, 0), (90, -40, 0), (-90, 45, 10), (-90, -45, 10)]
    rows = []
    for t in range(frames):
        a = math.radians(0.2 * t)
        v = []
        for x, y, z in local:
            v += [x * math.cos(a) - y * math.sin(a), z + 1500.0, x * math.sin(a) + y * math.cos(a)]
        rows.append(v)
    return rows


def csv_text(frames=120, rate="100.000000"):
    s = CSV.format(rate=rate)
    for t, v in enumerate(head_rows(frames, 100.0)):
        s += f"{t},{t / 100:.6f}," + ",".join(f"{x:.4f}" for x in v) + "\n"
    return s


def trc_text(frames=120, rate="100.00", nframes=None, markers="4"):
    s = TRC.format(rate=rate, frames=frames if nframes is None else nframes, markers=markers)
    for t, v in enumerate(head_rows(frames, 100.0)):
        s += f"{t + 1}\t{t / 100:.4f}\t" + "\t".join(f"{x:.4f}" for x in v) + "\n"
    return s


def bvh_text(frames=120, channels="Zrotation Xrotation Yrotation", frames_line=None, ft="0.01", nval=None):
    nch = len(channels.split())
    s = ("HIERARCHY\nROOT Head\n{\n\tOFFSET 0 0 0\n\tCHANNELS %d %s\n\tEnd Site\n\t{\n\t\tOFFSET 0 10 0\n\t}\n}\n"
         "MOTION\nFrames: %s\nFrame Time: %s\n" % (nch, channels, frames if frames_line is None else frames_line, ft))
    for t in range(frames):
        s += " ".join(f"{0.2 * t * (k + 1) / nch:.6f}" for k in range(nval or nch)) + "\n"
    return s


# ----------------------------------------------------------------------------- running
def run(cmd, cwd, timeout=TIMEOUT):
    full = f"ulimit -v {MEM_KB}; exec " + " ".join(_q(c) for c in cmd)
    t0 = time.time()
    try:
        env = {k: v for k, v in os.environ.items() if "BACKTRACE" not in k}
        p = subprocess.run(["bash", "-c", full], cwd=cwd, capture_output=True, timeout=timeout, env=env)
        return p.returncode, p.stdout.decode(errors="replace"), p.stderr.decode(errors="replace"), time.time() - t0
    except subprocess.TimeoutExpired as e:
        return "timeout", "", (e.stderr or b"").decode(errors="replace"), timeout


def _q(s):
    s = str(s)
    return "'" + s.replace("'", "'\\''") + "'"


def temporaries(d):
    out = []
    for root, dirs, files in os.walk(d):
        for f in files + dirs:
            if ".tmp" in f or "hms-tmp" in f or "hms-old" in f:
                out.append(os.path.join(root, f))
    return out


def classify(rc, err, names):
    if rc == 0:
        return "ok"
    if rc == 2:
        return "usage"
    if rc == 1:
        low = err.lower()
        return "error" if any(n.lower() in low for n in names) else "unclear"
    return "crash"


class Census:
    def __init__(self):
        self.cases = []

    def add(self, group, label, rc, err, names, partial=False, expect_error=False):
        outcome = classify(rc, err, names)
        self.cases.append({"group": group, "case": label, "rc": rc, "outcome": outcome, "partial": partial,
                           "accepted_bad": outcome == "ok" and expect_error,
                           "message": " | ".join(err.strip().splitlines()[:3])[:400]})

    def summary(self):
        s = {"cases": len(self.cases)}
        for k in ("ok", "error", "unclear", "crash", "usage"):
            s[k] = sum(c["outcome"] == k for c in self.cases)
        s["partial"] = sum(c["partial"] for c in self.cases)
        s["accepted_bad"] = sum(c["accepted_bad"] for c in self.cases)
        groups = {}
        for c in self.cases:
            g = groups.setdefault(c["group"], {"cases": 0, "crash": 0, "unclear": 0, "partial": 0, "usage": 0})
            g["usage"] += c["outcome"] == "usage"
            g["cases"] += 1
            g["crash"] += c["outcome"] == "crash"
            g["unclear"] += c["outcome"] == "unclear"
            g["partial"] += c["partial"]
        s["groups"] = groups
        s["crashes"] = [c for c in self.cases if c["outcome"] == "crash"]
        s["unclear_cases"] = [c for c in self.cases if c["outcome"] == "unclear"]
        s["partial_cases"] = [c for c in self.cases if c["partial"]]
        s["accepted_bad_cases"] = [c for c in self.cases if c["accepted_bad"]]
        s["all"] = self.cases
        return s


def head_motion(xt, inp, out, markers, extra=()):
    m = ",".join(markers)
    return [xt, "head-motion", "--input", inp, "--markers", m, "--front", ",".join(markers[:2]),
            "--back", ",".join(markers[2:4]), "--out", out, *extra]


def mutate_bytes(rng, b, kind):
    b = bytearray(b)
    if kind == "truncate":
        return bytes(b[: rng.randrange(0, len(b))])
    if kind == "flip":
        lim = min(len(b), 4096)
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(lim)
            b[i] ^= 1 << rng.randrange(8)
        return bytes(b)
    raise ValueError(kind)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--xtask", required=True)
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--out", default=None)
    ap.add_argument("--kills", type=int, default=20)
    a = ap.parse_args()
    xt = os.path.abspath(a.xtask)
    rng = random.Random(a.seed)
    work = a.out or tempfile.mkdtemp(prefix="hms-hostile-")
    os.makedirs(work, exist_ok=True)
    cen = Census()
    hm4 = ["LF", "RF", "LB", "RB"]

    def hm_case(group, label, name, data, markers=hm4, extra=(), expect_error=True, mode="wb"):
        d = os.path.join(work, group)
        os.makedirs(d, exist_ok=True)
        p = os.path.join(d, name)
        with open(p, mode) as f:
            f.write(data)
        out = os.path.join(d, name + ".out.npy")
        for stale in (out, out[:-4] + ".json"):
            if os.path.exists(stale):
                os.remove(stale)
        rc, _, err, _ = run(head_motion(xt, p, out, markers, extra), d)
        cen.add(group, label, rc, err, [name], partial=bool(temporaries(d)), expect_error=expect_error)
        for t in temporaries(d):
            (shutil.rmtree if os.path.isdir(t) else os.remove)(t)

    # --- C3D: the real fixture, truncated and bit-flipped.
    tennis = open(TENNIS, "rb").read()
    tm = ["LFHD", "RFHD", "LBHD", "RBHD"]
    for i in range(20):
        hm_case("c3d-fixture", f"truncate-{i}", f"t{i}.c3d", mutate_bytes(rng, tennis, "truncate"), tm)
    for i in range(30):
        hm_case("c3d-fixture", f"flip-{i}", f"f{i}.c3d", mutate_bytes(rng, tennis, "flip"), tm, expect_error=False)
    # --- C3D: header and parameter fields replaced by extreme values.
    ext_u16 = [0, 1, 0x7FFF, 0x8000, 0xFFFF]
    ext_f = [0.0, -0.0, 1e-30, -1e-30, 3e38, -3e38, float("nan"), float("inf")]
    for word in (2, 3, 4, 5, 9):
        for v in ext_u16:
            b = bytearray(tennis)
            b[2 * (word - 1):2 * word] = struct.pack("<H", v)
            hm_case("c3d-header", f"word{word}={v}", f"h{word}_{v}.c3d", bytes(b), tm, expect_error=False)
    for word in (7, 11):
        for v in ext_f:
            b = bytearray(tennis)
            b[2 * (word - 1):2 * word + 2] = struct.pack("<f", v)
            hm_case("c3d-header", f"float-word{word}={v}", f"hf{word}_{v}.c3d", bytes(b), tm, expect_error=False)
    for v in ext_f:
        hm_case("c3d-param", f"RATE={v}", f"rate_{v}.c3d", c3d_bytes(rate=v))
        hm_case("c3d-param", f"SCALE={v}", f"scale_{v}.c3d", c3d_bytes(scale=v, header_scale=v), expect_error=False)
        # Valid results too: the header and the data agree on 120 frames.
        hm_case("c3d-param", f"LONG_FRAMES={v}", f"lf_{v}.c3d", c3d_bytes(frames_param=65535, long_frames=v),
                expect_error=False)
    for v in ext_u16:
        hm_case("c3d-param", f"FRAMES={v}", f"fr_{v}.c3d", c3d_bytes(frames_param=v), expect_error=False)
        hm_case("c3d-param", f"USED={v}", f"used_{v}.c3d", c3d_bytes(used=v), expect_error=False)
        hm_case("c3d-param", f"DATA_START={v}", f"ds_{v}.c3d", c3d_bytes(data_start=v), expect_error=False)
    # Disagreements other writers produce (the data are complete and consistent with POINT:*).
    hm_case("c3d-vendor", "header-last-1149", "optotrak.c3d", c3d_bytes(frames=29, header_last=1149),
            expect_error=False)
    hm_case("c3d-vendor", "header-points-wrong", "hpts.c3d", c3d_bytes(header_points=7), expect_error=False)
    hm_case("c3d-vendor", "header-start-wrong", "hds.c3d", c3d_bytes(header_start=40), expect_error=False)
    hm_case("c3d-vendor", "header-scale-sign", "hsc.c3d", c3d_bytes(header_scale=1.0), expect_error=False)
    for i in range(20):
        hm_case("c3d-small", f"flip-{i}", f"s{i}.c3d", mutate_bytes(rng, c3d_bytes(), "flip"), expect_error=False)
        hm_case("c3d-small", f"truncate-{i}", f"st{i}.c3d", mutate_bytes(rng, c3d_bytes(), "truncate"))

    # --- Motive CSV and TRC.
    for r in ["1e-30", "0", "-1", "NaN", "inf", "1e308", "abc", "99999999999999"]:
        hm_case("csv", f"rate={r}", f"r_{r}.csv", csv_text(rate=r).encode())
        hm_case("trc", f"rate={r}", f"r_{r}.trc", trc_text(rate=r).encode())
    hm_case("csv", "bom", "bom.csv", b"\xef\xbb\xbf" + csv_text().encode(), expect_error=False)
    hm_case("csv", "valid", "ok.csv", csv_text().encode(), expect_error=False)
    hm_case("trc", "valid", "ok.trc", trc_text().encode(), expect_error=False)
    for nm in ["99999999999", "0", "-1", "4.5"]:
        hm_case("trc", f"NumMarkers={nm}", f"nm_{nm}.trc", trc_text(markers=nm).encode())
    hm_case("trc", "NumFrames=1e15", "nf.trc", trc_text(nframes="1000000000000000").encode(), expect_error=False)
    for i in range(15):
        hm_case("csv", f"truncate-{i}", f"t{i}.csv", mutate_bytes(rng, csv_text().encode(), "truncate"),
                expect_error=False)
        hm_case("trc", f"truncate-{i}", f"t{i}.trc", mutate_bytes(rng, trc_text().encode(), "truncate"),
                expect_error=False)
        hm_case("csv", f"flip-{i}", f"f{i}.csv", mutate_bytes(rng, csv_text().encode(), "flip"), expect_error=False)
        hm_case("trc", f"flip-{i}", f"f{i}.trc", mutate_bytes(rng, trc_text().encode(), "flip"), expect_error=False)

    # --- head-motion output rate.
    ok_c3d = os.path.join(work, "ok.c3d")
    open(ok_c3d, "wb").write(c3d_bytes())
    for r in ["1e9", "1e-30", "0", "-1", "NaN", "inf"]:
        out = os.path.join(work, "rate.npy")
        rc, _, err, _ = run(head_motion(xt, ok_c3d, out, hm4, ["--rate=" + r]), work)
        cen.add("head-motion-rate", f"--rate {r}", rc, err, ["rate", r.lower()], partial=bool(temporaries(work)),
                expect_error=True)

    # --- A failing --bvh write must not replace an earlier --out.
    d = os.path.join(work, "unit")
    os.makedirs(d, exist_ok=True)
    out = os.path.join(d, "h.npy")
    rc, _, err, _ = run(head_motion(xt, ok_c3d, out, hm4), d)
    before = open(out, "rb").read()
    rc, _, err, _ = run(head_motion(xt, ok_c3d, out, hm4, ["--rate", "50", "--bvh", os.path.join(d, "no/such/dir/h.bvh")]), d)
    changed = open(out, "rb").read() != before
    cen.add("head-motion-unit", "failing --bvh after --out", rc, err, ["h.bvh"], partial=changed or bool(temporaries(d)),
            expect_error=True)

    # --- BVH through blender-check (needs Blender) and, where supported, head-motion.
    have_blender = shutil.which("blender") is not None
    bvh_cases = [
        ("one-channel", bvh_text(channels="Zrotation")),
        ("frames-huge", bvh_text(frames_line="99999999999999")),
        ("frame-time-0", bvh_text(ft="0")),
        ("frame-time-neg", bvh_text(ft="-0.01")),
        ("frame-time-nan", bvh_text(ft="nan")),
        ("frame-time-tiny", bvh_text(ft="1e-30")),
        ("wrong-row", bvh_text(nval=2)),
        ("nan-values", bvh_text().replace("0.200000", "nan", 1)),
        ("inf-values", bvh_text().replace("0.200000", "inf", 1)),
        ("empty-motion", bvh_text(frames=0)),
        ("truncated", bvh_text()[: len(bvh_text()) // 2]),
    ]
    for label, text in bvh_cases:
        dd = os.path.join(work, "bvh")
        os.makedirs(dd, exist_ok=True)
        p = os.path.join(dd, label + ".bvh")
        open(p, "w").write(text)
        if have_blender:
            rc, _, err, _ = run([xt, "blender-check", "--bvh", p], dd, timeout=120)
            tmpjson = [f for f in os.listdir(tempfile.gettempdir()) if f.startswith("hms-blender-")]
            cen.add("blender-check", label, rc, err, [label + ".bvh"], partial=bool(tmpjson), expect_error=True)
            for f in tmpjson:
                os.remove(os.path.join(tempfile.gettempdir(), f))
        rc, _, err, _ = run([xt, "head-motion", "--input", p, "--joint", "Head", "--out", p + ".npy"], dd)
        cen.add("bvh-head-motion", label, rc, err, [label + ".bvh"], partial=bool(temporaries(dd)),
                expect_error=label != "one-channel")

    # --- simulate: absurd sizes, an existing corpus folder.
    sd = os.path.join(work, "sim")
    os.makedirs(sd, exist_ok=True)
    for m in ["1e9", "0", "-1", "NaN"]:
        rc, _, err, _ = run([xt, "simulate", "--out", os.path.join(sd, "m" + m), "--minutes=" + m], sd, timeout=TIMEOUT)
        cen.add("simulate", f"--minutes {m}", rc, err, ["minutes"], partial=bool(temporaries(sd)), expect_error=True)
    corpus = os.path.join(sd, "corpus")
    rc, _, err, _ = run([xt, "simulate", "--out", corpus, "--minutes", "0.1", "--speakers", "1", "--recordings", "3"], sd)
    mpath = os.path.join(corpus, "manifest.toml")
    man0 = open(mpath).read() if os.path.exists(mpath) else ""
    rc, _, err, _ = run([xt, "simulate", "--out", corpus, "--minutes", "0.1", "--speakers", "1", "--recordings", "3",
                         "--seed", "5"], sd)
    overwritten = os.path.exists(mpath) and open(mpath).read() != man0
    cen.add("simulate", "existing folder", rc, err, ["corpus"], partial=overwritten, expect_error=True)

    # --- manifests: several problems at once.
    if man0:
        text = man0
        bad = text.replace('split = "train"', 'split = "train"\nsplitt = 1\ncolour = "red"', 1)
        bad = bad.replace('channel = 0', 'channel = "zero"', 1)
        bad = bad.replace('speaker = "spk1"', '', 1)
        bad = bad.replace('mocap/spk1_rec2.c3d', 'mocap/missing.c3d', 1)
        mp = os.path.join(corpus, "bad.toml")
        open(mp, "w").write(bad)
        rc, _, err, _ = run([xt, "corpus-stats", "--manifest", mp], corpus)
        want = ["splitt", "colour", "channel", "speaker", "missing.c3d"]
        found = sum(w in err for w in want)
        cen.add("manifest", f"5 problems (found {found})", rc if found == len(want) else 1,
                err if found == len(want) else "", ["bad.toml"], expect_error=True)

    # --- interruptions (SIGKILL at random points), then the same command run again.
    kills = {"head-motion": {"runs": 0, "mixed": 0, "temporaries_when_killed": 0, "temporaries_after_rerun": 0},
             "simulate": {"runs": 0, "partial_folder": 0, "temporaries_when_killed": 0,
                          "temporaries_after_rerun": 0}}
    d = os.path.join(work, "kill")
    os.makedirs(d, exist_ok=True)
    out, bvh = os.path.join(d, "h.npy"), os.path.join(d, "h.bvh")
    big = os.path.join(d, "big.c3d")
    open(big, "wb").write(c3d_bytes(frames=20000))
    paths = (out, out[:-4] + ".json", bvh)
    run(head_motion(xt, big, out, hm4, ["--rate", "100", "--bvh", bvh]), d)
    old = tuple(open(x, "rb").read() for x in paths)
    new_cmd = head_motion(xt, big, out, hm4, ["--rate", "50", "--bvh", bvh])
    _, _, _, dur = run(new_cmd, d)
    new = tuple(open(x, "rb").read() for x in paths)
    for i in range(a.kills):
        for pth, content in zip(paths, old):
            open(pth, "wb").write(content)
        p = subprocess.Popen(new_cmd, cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.0, dur * 1.1))
        p.send_signal(signal.SIGKILL)
        p.wait()
        got = tuple(open(x, "rb").read() if os.path.exists(x) else None for x in paths)
        k = kills["head-motion"]
        k["runs"] += 1
        k["mixed"] += got != old and got != new
        k["temporaries_when_killed"] += bool(temporaries(d))
        run(new_cmd, d)
        t = temporaries(d)
        k["temporaries_after_rerun"] += bool(t)
        for x in t:
            os.remove(x)
    sd = os.path.join(work, "killsim")
    os.makedirs(sd, exist_ok=True)
    simargs = ["--minutes", "0.2", "--speakers", "1", "--recordings", "3"]
    t0 = time.time()
    ref = os.path.join(sd, "ref")
    run([xt, "simulate", "--out", ref] + simargs, sd)
    sdur = time.time() - t0
    ref_files = sorted(os.path.relpath(os.path.join(r, f), ref) for r, _, fs in os.walk(ref) for f in fs)
    for i in range(max(4, a.kills // 2)):
        target = os.path.join(sd, f"c{i}")
        cmd = [xt, "simulate", "--out", target] + simargs
        p = subprocess.Popen(cmd, cwd=sd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.0, sdur))
        p.send_signal(signal.SIGKILL)
        p.wait()
        k = kills["simulate"]
        k["runs"] += 1
        if os.path.isdir(target):
            files = sorted(os.path.relpath(os.path.join(r, f), target) for r, _, fs in os.walk(target) for f in fs)
            k["partial_folder"] += files != ref_files
        k["temporaries_when_killed"] += bool(temporaries(sd))
        run(cmd, sd)
        k["temporaries_after_rerun"] += bool(temporaries(sd))
        for x in sorted(temporaries(sd), key=len):
            if os.path.isdir(x):
                shutil.rmtree(x, ignore_errors=True)
            elif os.path.exists(x):
                os.remove(x)

    s = cen.summary()
    s["interruptions"] = kills
    s["xtask"] = xt
    print(json.dumps(s, indent=1, default=str))


if __name__ == "__main__":
    main()
