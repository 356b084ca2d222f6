#!/usr/bin/env python3
"""Robustness sweep of myomesh-worker and myomesh: every numeric option at its minimum, maximum,
just outside, and a "merely too large" value, plus bad files. Prints a Markdown table (command,
value, exit code, seconds, peak RSS, longest silence on stderr, message) for docs/robustness.md.

    python3 docs/sweep.py [--bin target/release] [--only SUBSTRING] [--timeout 30]

Each case runs with a timeout (default 30 s) and a memory watchdog (default 8 GiB RSS, the
process is killed and the row says so). Peak RSS comes from wait4(2). Inputs are generated in
a scratch folder (see `inputs`); the biceps comes from ../shared/data.
"""
import argparse, os, re, signal, struct, subprocess, sys, tempfile, threading, time, math

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DATA = os.path.join(ROOT, "..", "shared", "data")

# Text that is Rust's Debug formatting rather than a message for people.
DEBUG = re.compile(r"Some\(|None\b|Err\(|Ok\(|\w+ \{ \w+: |\[\d+\.\d+, |\bOs \{|kind: |\"\w+\": ")


def inputs(d):
    """Writes the bad and good input files into d; returns a dict name -> path."""
    src = os.path.join(DATA, "biceps_full.stl")
    b = open(src, "rb").read()
    n = struct.unpack("<I", b[80:84])[0]
    tris = [struct.unpack("<12fH", b[84 + 50 * i:134 + 50 * i]) for i in range(n)]
    p = lambda name: os.path.join(d, name)

    def wbin(name, ts, count=None):
        with open(p(name), "wb") as f:
            f.write(b"x" * 80)
            f.write(struct.pack("<I", len(ts) if count is None else count))
            for t in ts:
                f.write(struct.pack("<12fH", *t))

    def wascii(name, ts, cut=None):
        s = ["solid m"]
        for t in ts:
            s += [" facet normal %g %g %g" % t[0:3], "  outer loop"]
            s += ["   vertex %r %r %r" % t[3 + 3 * k:6 + 3 * k] for k in range(3)]
            s += ["  endloop", " endfacet"]
        txt = "\n".join(s + ["endsolid m"]) + "\n"
        open(p(name), "w").write(txt[:cut] if cut else txt)

    open(p("biceps.stl"), "wb").write(b)
    open(p("empty.stl"), "wb").close()
    open(p("random.stl"), "wb").write(bytes((i * 7919 + 13) % 251 for i in range(5000)))
    open(p("trunc.stl"), "wb").write(b[: len(b) // 2 + 17])
    wbin("count_huge.stl", tris[:10], count=4_000_000_000)
    wascii("ascii.stl", tris)
    wascii("ascii_trunc.stl", tris, cut=100000)
    open(p("ascii_garbage.stl"), "w").write("solid x\n facet normal 0 0 1\n outer loop\n vertex 1 2 banana\n")
    for name, v in [("nan.stl", float("nan")), ("inf.stl", float("inf"))]:
        ts = list(tris)
        t = list(ts[5]); t[4] = v; ts[5] = tuple(t)
        wbin(name, ts)
    ts = list(tris); t = list(ts[7]); t[6:9] = t[3:6]; ts[7] = tuple(t)
    wbin("degenerate.stl", ts)
    wbin("open.stl", tris[:100] + tris[130:])
    shifted = [tuple(list(t[:3]) + [t[3] + 200, t[4], t[5], t[6] + 200, t[7], t[8], t[9] + 200, t[10], t[11], t[12]]) for t in tris]
    wbin("twoloops.stl", tris + shifted)
    wbin("flat.stl", [(0, 0, 1, 0, 0, 0, 1, 0, 0, 1, 1, 0, 0), (0, 0, 1, 0, 0, 0, 1, 1, 0, 0, 1, 0, 0)])
    sp, N = [], 40
    def pt(i, j):
        th, ph = math.pi * i / N, 2 * math.pi * j / N
        return (50 * math.sin(th) * math.cos(ph), 50 * math.sin(th) * math.sin(ph), 100 + 50 * math.cos(th))
    for i in range(N):
        for j in range(N):
            a, b2, c, e = pt(i, j), pt(i + 1, j), pt(i + 1, j + 1), pt(i, j + 1)
            if i > 0:
                sp.append((0, 0, 0) + a + b2 + e + (0,))
            if i < N - 1:
                sp.append((0, 0, 0) + b2 + c + e + (0,))
    wbin("sphere.stl", sp)
    open(p("afile"), "w").write("not a directory\n")
    os.makedirs(p("adir"), exist_ok=True)
    open(p("spec_bad.json"), "w").write('{"surface": "biceps.stl", "mesh": {"slices": 0, "gird": 3}}')
    open(p("spec_big.json"), "w").write('{"surface": "biceps.stl", "fibers": {"fibers": 4097}}')
    open(p("spec_ok.json"), "w").write('{"surface": "biceps.stl"}')
    open(p("spec_notjson.json"), "w").write('{"surface": ')
    return {k: p(k) for k in os.listdir(d)}


def run(cmd, timeout, mem_limit, env):
    """Runs cmd; returns (code, seconds, peak_rss_mb, longest_silence_s, stderr, stdout)."""
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    lines, out, note = [], [], []
    def read_err():
        for line in iter(proc.stderr.readline, b""):
            lines.append((time.monotonic() - start, line.decode(errors="replace").rstrip()))
    def read_out():
        for line in iter(proc.stdout.readline, b""):
            out.append(line.decode(errors="replace").rstrip())
    te, to = threading.Thread(target=read_err), threading.Thread(target=read_out)
    te.start(); to.start()
    done = threading.Event()
    def watch():
        while not done.is_set():
            t = time.monotonic() - start
            try:
                rss = int(open(f"/proc/{proc.pid}/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
            except (OSError, IndexError, ValueError):
                rss = 0
            if rss > mem_limit:
                note.append(f"killed by the sweep at {rss / 2**30:.1f} GiB RSS")
                proc.kill(); return
            if t > timeout:
                note.append(f"timeout {timeout} s")
                proc.kill(); return
            time.sleep(0.05)
    tw = threading.Thread(target=watch); tw.start()
    _, status, ru = os.wait4(proc.pid, 0)
    done.set()
    code = os.waitstatus_to_exitcode(status)
    proc.returncode = code
    secs = time.monotonic() - start
    tw.join(); te.join(); to.join()
    stamps = [0.0] + [t for t, _ in lines] + [secs]
    silence = max(b - a for a, b in zip(stamps, stamps[1:]))
    if code < 0:
        code = 128 - code
    return code, secs, ru.ru_maxrss / 1024, silence, [l for _, l in lines], out, note


def cases(f):
    W, C = "myomesh-worker", "myomesh"
    bic = f["biceps.stl"]
    fz = ["--z-range", "72:220"]
    out = lambda: ["--out", os.path.join(SCRATCH, "out")]
    outf = lambda ext="stl": ["--out", os.path.join(SCRATCH, "out." + ext)]
    L = []
    def add(cmd, args, note=""):
        L.append((cmd, args, note))
    # mesh3d / study share MeshArgs.
    for sub in ["mesh3d"]:
        for flag, vals in [
            ("--slices", ["1", "2", "100000", "100001", "20000"]),
            ("--grid", ["2", "3", "2001", "2002", "401", "801"]),
            ("--points-per-ring", ["7", "8", "100000", "100001", "16000", "30000"]),
            ("--z-range", ["260:40", "40:40", "nan:260", "-1e9:1e9", "40:1e12", "300:400"]),
            ("--scale", ["0", "-1", "1e-9", "1e9", "1e10", "inf"]),
            ("--start-x", ["-1e9", "1e9", "1e10", "nan"]),
            ("--translate", ["1e9,0,0", "1e10,0,0", "nan,0,0", "1,2"]),
            ("--timestamp", ["-1", "0", "2147483647", "2147483648"]),
            ("--seed", ["0", "18446744073709551615", "-1"]),
        ]:
            for v in vals:
                add(W, [sub, "--surface", bic, flag, v] + out())
        add(W, [sub, "--surface", bic, "--grid", "2001", "--points-per-ring", "8000"] + out())
        add(W, [sub, "--surface", bic, "--grid", "201", "--points-per-ring", "800", "--slices", "1001"] + out())
        add(W, [sub, "--surface", bic, "--triangulation", "cdt", "--grid", "51", "--points-per-ring", "2000"] + out())
        add(W, [sub, "--surface", bic, "--triangulation", "cdt", "--points-per-ring", "20000"] + out())
        add(W, [sub, "--surface", bic, "--triangulation", "hull", "--points-per-ring", "20000"] + out())
        add(W, [sub, "--surface", bic, "--improve", "--grid", "401", "--points-per-ring", "1600"] + out())
    for name in ["empty.stl", "random.stl", "trunc.stl", "count_huge.stl", "ascii.stl", "ascii_trunc.stl",
                 "ascii_garbage.stl", "nan.stl", "inf.stl", "degenerate.stl", "open.stl", "twoloops.stl",
                 "flat.stl", "sphere.stl", "afile", "adir", "missing.stl"]:
        add(W, ["mesh3d", "--surface", f.get(name, os.path.join(SCRATCH, name))] + out(), "bad file")
    add(W, ["mesh3d", "--surface", f["degenerate.stl"], "--drop-degenerate"] + out(), "bad file")
    add(W, ["mesh3d", "--surface", f["twoloops.stl"], "--loops", "largest"] + out(), "bad file")
    add(W, ["mesh3d", "--surface", bic, "--out", f["afile"]], "out = existing file")
    add(W, ["mesh3d", "--surface", bic, "--out", "/proc/myomesh/out"], "unwritable out")
    add(W, ["mesh3d", "--surface", bic, "--out", f["afile"] + "/sub"], "out below a file")
    # study
    for v in ["0", "1", "1000000"]:
        add(W, ["study", "--surface", bic, "--repeat", v] + out())
    add(W, ["study", "--surface", bic, "--grid", "2001", "--points-per-ring", "8000"] + out())
    add(W, ["study", "--surface", f["flat.stl"]] + out(), "bad file")
    add(W, ["study", "--surface", bic, "--slices", "20000", "--repeat", "1"] + out())
    # fibers
    for flag, vals in [
        ("--fibers", ["1", "2", "3", "4097", "4099", "1025", "257", "129"]),
        ("--fine", ["1", "3", "100"]),
        ("--step", ["0", "-1", "1e-9", "1e-4", "1e6", "1e7", "nan"]),
        ("--refinement", ["0", "1", "16", "17", "8"]),
        ("--element-length", ["0", "1e-6", "1e-4", "1e-3", "1e9"]),
        ("--max-steps", ["0", "1", "18446744073709551615"]),
        ("--level", ["0", "4"]),
    ]:
        for v in vals:
            add(W, ["fibers", "--surface", bic] + fz + [flag, v] + out())
    add(W, ["fibers", "--surface", bic, "--z-range", "40:260", "--slices", "2001"] + out())
    add(W, ["fibers", "--surface", bic] + fz + ["--grid", "101", "--points-per-ring", "400"] + out())
    add(W, ["fibers", "--surface", bic] + fz + ["--fibers", "65", "--element-length", "1e-3"] + out())
    add(W, ["fibers", "--surface", bic] + fz + ["--algorithm", "parallel", "--level", "3"] + out())
    add(W, ["fibers", "--surface", bic] + fz + ["--algorithm", "parallel", "--elements-x", "1001"] + out())
    add(W, ["fibers", "--surface", bic] + fz + ["--algorithm", "parallel", "--elements-z", "0"] + out())
    add(W, ["fibers", "--surface", bic] + fz + ["--algorithm", "parallel", "--elements-z", "100000"] + out())
    add(W, ["fibers", "--surface", f["sphere.stl"], "--z-range", "60:140"] + out(), "bad file")
    add(W, ["fibers", "--surface", bic, "--z-range", "72:220", "--out", f["afile"]], "out = existing file")
    # fiber-study
    for v in ["1", "2", "3", "4097", "129"]:
        add(W, ["fiber-study", "--surface", bic, "--fibers", v] + out())
    for v in ["0", "1e-9", "1e6"]:
        add(W, ["fiber-study", "--surface", bic, "--step", v] + out())
    # layers
    for flag, vals in [
        ("--slices", ["1", "2", "100000", "20000"]),
        ("--fat-thickness", ["-1", "0", "1e9", "nan"]),
        ("--fat-layers", ["0", "1", "100", "101"]),
        ("--muscle-z", ["220:72", "-1e9:1e9"]),
        ("--distal", ["72:40", "30:72", "-1e9:72"]),
        ("--proximal", ["220:260", "220:1e9"]),
        ("--heads", ["260:300", "300:260"]),
    ]:
        for v in vals:
            add(W, ["layers", "--surface", bic, flag, v] + out())
    add(W, ["layers", "--surface", bic, "--slices", "2001", "--fat-layers", "100", "--distal", "30:72",
            "--proximal", "220:260", "--heads", "260:300"] + out())
    add(W, ["layers", "--surface", f["open.stl"]] + out(), "bad file")
    # surface
    for flag, vals in [("--scale", ["0", "-1", "1e-9", "1e9", "1e10"]), ("--translate", ["1e9,0,0", "nan,0,0"]),
                       ("--rotate", ["1e9,0,0", "nan,0,0", "360,0,0"])]:
        for v in vals:
            add(W, ["surface", "--surface", bic, flag, v] + outf())
    for name in ["random.stl", "trunc.stl", "count_huge.stl", "ascii.stl", "open.stl", "flat.stl", "nan.stl"]:
        add(W, ["surface", "--surface", f[name], "--remove-interior", "--close-holes", "--align-z"] + outf(), "bad file")
    add(W, ["surface", "--surface", bic, "--out", f["adir"]], "out = existing dir")
    add(W, ["surface", "--surface", bic, "--out", os.path.join(SCRATCH, "new", "deep", "s.stl")], "out in a new folder")
    add(W, ["surface", "--surface", os.path.join(DATA, "left_biceps_brachii.stl"), "--remove-interior", "--close-holes"] + outf())
    # spline
    for flag, vals in [("--rings", ["3", "4", "1000", "1001", "500"]), ("--points", ["5", "6", "1000", "1001", "500"]),
                       ("--z-range", ["222:70", "0:1e9", "-1e9:1e9"])]:
        for v in vals:
            add(W, ["spline", "--surface", bic, flag, v] + outf())
    add(W, ["spline", "--surface", bic, "--rings", "1000", "--points", "1000"] + outf())
    add(W, ["spline", "--surface", f["sphere.stl"], "--z-range", "60:140"] + outf(), "bad file")
    add(W, ["spline", "--surface", f["twoloops.stl"]] + outf(), "bad file")
    # phantom / images
    for v in ["1", "2", "2000", "2001", "500"]:
        add(W, ["phantom", "--slices", v] + out())
    add(W, ["phantom", "--shape", "nope"] + out())
    ph = os.path.join(SCRATCH, "phantom")
    add(W, ["phantom", "--slices", "61", "--out", ph], "setup for images")
    for flag, vals in [("--points", ["5", "6", "1000", "1001"]), ("--pixel-size", ["0", "-1", "1e-9", "1e9", "nan"]),
                       ("--slice-thickness", ["0", "1e-9", "1e9"]), ("--z0", ["1e300", "nan"])]:
        for v in vals:
            add(W, ["images", "--stack", ph, "--pixel-size", "0.5", "--slice-thickness", "2", flag, v] + outf())
    add(W, ["images", "--stack", SCRATCH + "/adir", "--pixel-size", "1", "--slice-thickness", "1"] + outf(), "empty stack")
    # synth / demo
    for a, l in [("7", "120"), ("8", "3"), ("96", "2"), ("100000", "100000"), ("10000", "10000"), ("3000", "3000")]:
        add(W, ["synth", "--around", a, "--along", l] + outf())
    add(W, ["synth", "--shape", "nope"] + outf())
    add(W, ["demo", "--shape", "nope"] + out())
    # bench
    for v in ["0", "1", "1000000"]:
        add(W, ["bench", "--surface", bic, "--repeat", v])
    add(W, ["bench", "--surface", bic, "--atlas", f["random.stl"], "--repeat", "1"])
    add(W, ["bench", "--surface", bic, "--fibers", "4097", "--repeat", "1"])
    add(W, ["bench", "--surface", f["random.stl"], "--repeat", "1"], "bad file")
    # run
    for name in ["spec_bad.json", "spec_big.json", "spec_ok.json", "spec_notjson.json"]:
        add(W, ["run", f[name]] + out())
    add(W, ["run", os.path.join(SCRATCH, "missing.json")] + out())
    # toolbox
    fib = FIBERS
    for flag, vals in [("--fine", ["0", "1", "15", "1000", "100000"])]:
        for v in vals:
            add(W, ["refine", fib, flag, v] + outf("bin"))
    for v in ["0", "1", "2", "1481", "1000000", "100000000"]:
        add(W, ["resample", fib, "--points", v] + outf("bin"))
    add(W, ["resample", fib, "--points", "100", "--z-range", "220:72"] + outf("bin"))
    for v in ["0", "-1", "1e300", "nan"]:
        add(W, ["scale", fib, "--factor", v] + outf("bin"))
    for v in ["1e300,0,0", "nan,0,0"]:
        add(W, ["translate", fib, "--by", v] + outf("bin"))
    for v in ["0", "1", "100000", "10000000"]:
        add(W, ["examine", fib, "--png-size", v])
    for v in ["0,1,1", "1,1,1", "1000,1,1", "2,2,2"]:
        add(W, ["sample", fib, "--stride", v] + outf("vtu"))
    for v in ["0,1,1", "1000,1,1", "100000,100000,100000"]:
        add(W, ["sample", fib, "--subdomains", v] + outf("json"))
    add(W, ["to-vtk", fib] + outf("vtu"))
    add(W, ["to-vtk", fib, "--out", os.path.join(SCRATCH, "out.txt")])
    for bad in ["trunc.bin", "random.stl", "empty.stl"]:
        add(W, ["examine", f.get(bad, os.path.join(SCRATCH, bad))], "bad file")
        add(W, ["refine", f.get(bad, os.path.join(SCRATCH, bad)), "--fine", "1"] + outf("bin"), "bad file")
    for k, m, p in [("33", "15", "1481"), ("4097", "4097", "1000000"), ("1", "0", "1")]:
        add(W, ["bench-files", "--dir", SCRATCH + "/bf", "--key", k, "--fine", m, "--points", p])
    for lv in ["0", "10", "64"]:
        add(W, ["sizes", "--levels", lv])
    add(W, ["sizes", "--elements", "0"])
    add(W, ["sizes", "--elements", "100000", "--fine", "100000", "--points", "1000000000"])
    # client: local validation only (no server: --server at a closed port)
    srv = ["--server", "http://127.0.0.1:9"]
    for extra in [["--slices", "0"], ["--slices", "100001"], ["--grid", "2002"], ["--fibers", "4097"],
                  ["--fibers", "1025"], ["--step", "-1"], ["--refinement", "17"], ["--z-range", "260:40"],
                  ["--scale", "-1"], ["--spec", f["spec_bad.json"]], ["--spec", f["spec_notjson.json"]],
                  ["--fibers", "4097", "--dry-run"], []]:
        add(C, srv + ["submit", bic] + extra, "no server" if not extra else "")
    for name in ["random.stl", "empty.stl", "missing.stl"]:
        add(C, srv + ["submit", f.get(name, os.path.join(SCRATCH, name))], "bad file")
    return L


def main():
    global SCRATCH, FIBERS
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release"))
    ap.add_argument("--only", default="")
    ap.add_argument("--timeout", type=float, default=30)
    ap.add_argument("--mem", type=float, default=8, help="GiB RSS at which a case is killed")
    a = ap.parse_args()
    SCRATCH = tempfile.mkdtemp(prefix="myomesh-sweep-")
    f = inputs(SCRATCH)
    FIBERS = os.path.join(SCRATCH, "9x9fibers.bin")
    env = dict(os.environ)
    env.pop("MYOMESH_MAX_MEMORY", None)
    env.pop("MYOMESH_MAX_SECONDS", None)
    subprocess.run([os.path.join(a.bin, "myomesh-worker"), "-q", "fibers", "--surface", f["biceps.stl"],
                    "--z-range", "72:220", "--fibers", "9", "--out", os.path.join(SCRATCH, "f9")], check=True, env=env)
    os.rename(os.path.join(SCRATCH, "f9", "9x9fibers.bin"), FIBERS)
    open(os.path.join(SCRATCH, "trunc.bin"), "wb").write(open(FIBERS, "rb").read()[:1000])
    f = {k: os.path.join(SCRATCH, k) for k in os.listdir(SCRATCH)}
    print("| command | value | exit | s | peak RSS MB | max silence s | message |")
    print("|---|---|---|---|---|---|---|")
    for cmd, args, note in cases(f):
        shown = " ".join(x.replace(SCRATCH + "/", "").replace(os.path.abspath(DATA) + "/", "") for x in args)
        shown = re.sub(r"--surface \S*biceps\S* ", "", shown)
        if a.only and a.only not in f"{cmd} {shown}":
            continue
        for o in ["out", "out.stl", "out.bin", "out.vtu", "out.json", "bf", "phantom"]:
            pass
        code, secs, rss, silence, err, out, wnote = run([os.path.join(a.bin, cmd)] + args, a.timeout, a.mem * 2**30, env)
        at = next((i for i, l in enumerate(err) if l.startswith("error:")), None)
        msg = None if at is None else " / ".join(l.strip() for l in err[at:])
        if msg is None:
            msg = (out[-1] if out else (err[-1] if err else ""))
        if any(DEBUG.search(l) for l in err if not l.startswith("{")):
            wnote.append("DEBUG FORMAT")
        if code in (101, 134, 137) or code >= 128:
            wnote.append("ABORT/SIGNAL")
        flag = " **" + "; ".join(wnote) + "**" if wnote else ""
        msg = msg.replace("|", "\\|")[:400]
        sub = args[0] if cmd.endswith("worker") else "myomesh " + " ".join(args[2:3])
        print(f"| {sub} | `{shown}` {note} | {code} | {secs:.2f} | {rss:.0f} | {silence:.1f} | {msg}{flag} |", flush=True)
        for o in ["out", "out.stl", "out.stl.json", "out.bin", "out.vtu", "out.json", "bf"]:
            pth = os.path.join(SCRATCH, o)
            subprocess.run(["rm", "-rf", pth])
    subprocess.run(["rm", "-rf", SCRATCH])


if __name__ == "__main__":
    main()
