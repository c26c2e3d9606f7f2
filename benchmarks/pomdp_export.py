"""The size of our .pomdp exports beside their POMDPX and beside the fewest bytes any
.pomdp can hold the model in (momdp_gen/formats/cassandra/bound.py), and what reading
the export back takes (issue 28): printed, never asserted. `make bench-export` runs
this on the models named, else on $MOMDP_APPL_EXAMPLES/*.pomdpx (APPL's examples, kept
outside the repository), else on ../shared/appl/models. Each read is a child process of
its own, so its peak memory is its own; times are CPU seconds (the machine is often
shared).

Then the writers' own memory (`make bench-export` too): RockSample_7_8 (or
$MOMDP_BENCH_FLAT) exported flat and written back as POMDPX, and the factored model
written as .pomdp, each in a child that resets its peak (clear_refs) once the model is
read: the write's CPU time, what it adds to the peak, the whole peak and the file."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
# the child's own peak: VmHWM (ru_maxrss would carry the parent's over the exec)
READ = """import re, resource, sys, time
from momdp_gen.formats.cassandra import read
t = time.process_time()
read.read(sys.argv[1])
try:
    peak = int(re.search(r"VmHWM:\\s*(\\d+)", open("/proc/self/status").read()).group(1))
except OSError:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(time.process_time() - t, peak)"""


# a child that reads a model, resets its peak, writes it: CPU s, bytes the write adds, whole peak
WRITE = """import re, sys, time
from momdp_gen import load_model
from momdp_gen.formats import write_model

def status(key):
    return int(re.search(key + r":\\s*(\\d+)", open("/proc/self/status").read()).group(1)) * 1024

m = load_model(sys.argv[1])
whole = status("VmHWM")
open("/proc/self/clear_refs", "w").write("5")
before = status("VmRSS")
t = time.process_time()
write_model(m, sys.argv[2])
print(time.process_time() - t, status("VmHWM") - before, max(whole, status("VmHWM")))"""


def write_figures(source: Path, tmp: str) -> None:
    """Writing `source` flat as POMDPX (through its .pomdp export) and as .pomdp."""
    from momdp_gen import load_model
    from momdp_gen.formats.cassandra import write
    flat = Path(tmp) / (source.stem + ".flat.pomdp")
    write.write(load_model(source), flat)
    print(f"== writing (load {os.getloadavg()[0]:.2f})")
    print(f"{'model':34} {'written':>10} {'write':>7} {'adds':>9} {'peak':>8}")
    for src, out in ((flat, Path(tmp) / "back.pomdpx"), (source, Path(tmp) / "out.pomdp")):
        r = subprocess.run([sys.executable, "-c", WRITE, str(src), str(out)], capture_output=True, text=True,
                           cwd=ROOT, check=True)
        cpu, grown, peak = r.stdout.split()
        print(f"{src.name + ' -> ' + out.suffix:34} {mb(out.stat().st_size):>10} {float(cpu):>6.1f}s "
              f"{int(grown) / 1e6:>6.0f} MB {int(peak) / 1e9:>6.2f}GB", flush=True)
        out.unlink()


def flat_source() -> Path | None:
    named = os.environ.get("MOMDP_BENCH_FLAT")
    if named:
        return Path(named)
    folder = os.environ.get("MOMDP_APPL_EXAMPLES")
    for cand in ([Path(folder) / "RockSample_7_8.pomdpx"] if folder else []) + [SHARED / "appl" / "models" /
                                                                                 "RockSample_7_8.pomdpx"]:
        if cand.exists():
            return cand
    return None


def models(argv) -> list[Path]:
    if argv:
        return [Path(a) for a in argv]
    folder = os.environ.get("MOMDP_APPL_EXAMPLES")
    folder = Path(folder) if folder else SHARED / "appl" / "models"
    return sorted(folder.glob("*.pomdpx"))


def mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def main(argv):
    sys.path.insert(0, str(ROOT))
    from momdp_gen import load_model
    from momdp_gen.formats.cassandra import bound, write
    print(f"== .pomdp exports (load {os.getloadavg()[0]:.2f})")
    print(f"{'model':24} {'POMDPX':>10} {'.pomdp':>10} {'ratio':>6} {'bound':>10} {'(names)':>10} "
          f"{'bound/POMDPX':>12} {'read':>7} {'peak':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for path in models(argv):
            m = load_model(path)
            out = Path(tmp) / (path.stem + ".pomdp")
            write.write(m, out)
            b = bound.lower_bound(m)
            r = subprocess.run([sys.executable, "-c", READ, str(out)], capture_output=True, text=True,
                               cwd=ROOT, check=True)
            cpu, peak_kb = r.stdout.split()
            size, src = out.stat().st_size, path.stat().st_size
            print(f"{path.stem:24} {mb(src):>10} {mb(size):>10} {size / src:>5.1f}x {mb(b.total):>10} "
                  f"{mb(b.names):>10} {b.total / src:>11.1f}x {float(cpu):>6.1f}s {int(peak_kb) / 1e6:>6.2f}GB",
                  flush=True)
            out.unlink()
        source = flat_source()
        if source is not None:
            write_figures(source, tmp)


if __name__ == "__main__":
    main(sys.argv[1:])
