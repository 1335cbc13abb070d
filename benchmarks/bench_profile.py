"""``make bench-profile``: where the compiled filter's time goes, phase by phase (issue 22).

numba's kernels cannot be profiled by function (the phases are inlined into one compiled loop, and
perf sees no symbols), so this script builds an *instrumented copy* of the package in a temporary
folder: :func:`fastslam_lite.slam.kernel.run_group` with the CPU's cycle counter
(``llvm.readcyclecounter``, the TSC on x86) read between its phases, summed into an array the copy
passes through the kernel's scratch.  Reading the counter costs a few tens of cycles, eight times
per row and observation step, against some 10^5 cycles of the step itself.  The copy is checked to
give the very numbers of the package (``x_est`` of every run, as bytes), so the profile is of the
filter the studies run.

Phases (in the order of a step; ``docs/protocol.md``):

    noise      the step's prediction noise drawn from the group's Generator (once per group, for all
               its rows: batching shares it)
    predict    the K control steps of every particle (FastSLAM 2.0: the noiseless motion and its
               covariance)
    expect     the expected set from the map before the update
    update     known association's updates and initialisations, or unknown association's gate,
               assignment and updates; FastSLAM 2.0's proposal; the misses and their policy
    normalise  log-sum-exp and Neff
    estimate   best particle, weighted mean, the cloud's covariance, the map snapshot
    resample   the particles' maps copied in place (when due)
    map size   the map-size record

The second table asks what the C library's functions cost, which the counters cannot separate
from the kernels' own code: each workload runs again in a child under ``perf record`` (when perf is
installed and allowed to sample), its filter calls alone sampled (perf's control fifo enables the
events around each call), and the samples of the main thread are split by library and symbol:
the compiled kernels (``[JIT]``), glibc's ``sin``/``cos``/``sincos``, ``atan2``, ``exp``, ``log``,
numpy's bit generator and the rest.  ``time x (1 - share)`` bounds what functions of the kernels'
own could give (issue 22's re-baseline): no function costs less than nothing.

Workloads: the rows 1 and 2 of ``bench.py`` (one run, N = 100 x 25 landmarks; one thesis
configuration, 4 variants x 10 seeds at 50 landmarks), and one dynamic-study configuration
(environment 5, 75 landmarks, ``vanish``, the six methods, 3 seeds) with known and with unknown
association, for each proposal.  Each is run once untimed, then once counted.

    .venv/bin/python benchmarks/bench_profile.py          # about 5 minutes (one compilation); writes
                                                          # the section *bench_profile* of results.md
    .venv/bin/python benchmarks/bench_profile.py --quick  # tiny cases; printed, nothing written
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

import _common as C  # noqa: E402

PHASES = ("noise", "predict", "expect", "update", "normalise", "estimate", "resample", "map size")

#: (label, ExperimentConfig keyword arguments; ``variants="DYNAMIC"``: the dynamic study's methods).
WORKLOADS = (
    ("one run: env 5, N = 100 x 25 landmarks, `original`, seed 0", dict(environment="5", landmarks=25, seeds=1,
                                                                        variants=["original"])),
    ("one configuration: env 5, 50 landmarks, p = 0.25, 4 variants x 10 seeds", dict(environment="5", landmarks=50,
                                                                                     seeds=10, miss_rate=0.25)),
    ("dynamic: env 5, 75 landmarks, vanish, 6 methods x 3 seeds, known, FastSLAM 1.0",
     dict(environment="5", landmarks=75, seeds=3, miss_rate=0.0, scenario="vanish", association="known",
          variants="DYNAMIC")),
    ("dynamic: the same, unknown association, FastSLAM 1.0",
     dict(environment="5", landmarks=75, seeds=3, miss_rate=0.0, scenario="vanish", association="unknown",
          variants="DYNAMIC")),
    ("dynamic: the same, known association, FastSLAM 2.0",
     dict(environment="5", landmarks=75, seeds=3, miss_rate=0.0, scenario="vanish", association="known",
          variants="DYNAMIC", proposal="fastslam2")),
    ("dynamic: the same, unknown association, FastSLAM 2.0",
     dict(environment="5", landmarks=75, seeds=3, miss_rate=0.0, scenario="vanish", association="unknown",
          variants="DYNAMIC", proposal="fastslam2")),
)

# --------------------------------------------------------------------------- the instrumented copy

COUNTER = '''
from llvmlite import ir as _profile_ir
from numba.core import types as _profile_types
from numba.extending import intrinsic as _profile_intrinsic


@_profile_intrinsic
def _cycles(typingctx):
    """The CPU's cycle counter (bench_profile.py's instrumented copy only)."""
    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.readcyclecounter",
                                              fnty=_profile_ir.FunctionType(_profile_ir.IntType(64), []))
        return builder.call(fn, [])
    return _profile_types.int64(), codegen

'''

#: (old, new) replacements in run_group's loop; each must match exactly once.
PATCHES = (
    ("    done = start\n    for j in range(first, J):\n", "    done = start\n    prof = scratch.prof\n"
     "    for j in range(first, J):\n"),
    ("        draw_noise(motion_rng", "        t0 = _cycles()\n        draw_noise(motion_rng"),
    ("        for v in range(V):\n            if fastslam2 and settings.motion == BICYCLE:",
     "        prof[0] += _cycles() - t0\n        for v in range(V):\n            t0 = _cycles()\n"
     "            if fastslam2 and settings.motion == BICYCLE:"),
    ("            expected, checks = expect_row", "            t1 = _cycles()\n            prof[1] += t1 - t0\n"
     "            expected, checks = expect_row"),
    ("            if inputs.unknown[v]:\n                associate_row",
     "            t2 = _cycles()\n            prof[2] += t2 - t1\n            if inputs.unknown[v]:\n"
     "                associate_row"),
    ("            rec.missed[j, v] /= N", "            t3 = _cycles()\n            prof[3] += t3 - t2\n"
     "            rec.missed[j, v] /= N"),
    ("            estimate(ps, v, j", "            t4 = _cycles()\n            prof[4] += t4 - t3\n"
     "            estimate(ps, v, j"),
    ("            due = inputs.obs_lap", "            t5 = _cycles()\n            prof[5] += t5 - t4\n"
     "            due = inputs.obs_lap"),
    ("            total = 0\n            for n in range(N):", "            t6 = _cycles()\n            prof[6] += t6 - t5\n"
     "            total = 0\n            for n in range(N):"),
    ("            rec.map_size[j, v] = total / N\n", "            rec.map_size[j, v] = total / N\n"
     "            prof[7] += _cycles() - t6\n"),
)


def _replace_once(text: str, old: str, new: str, where: str) -> str:
    if text.count(old) != 1:
        raise SystemExit(f"bench_profile: the pattern {old.splitlines()[0].strip()!r} is in {where} "
                         f"{text.count(old)} times, not once: update PATCHES to the kernel")
    return text.replace(old, new)


def instrumented_copy(root: Path) -> Path:
    """Copy the package beside this script into ``root`` and instrument its kernel; return ``root``."""
    shutil.copytree(HERE.parent / "fastslam_lite", root / "fastslam_lite",
                    ignore=shutil.ignore_patterns("__pycache__"))
    slam = root / "fastslam_lite" / "slam"
    kernel = (slam / "kernel.py").read_text()
    start, end = kernel.index("def run_group("), kernel.index("    return J, done")
    loop = kernel[start:end]
    for old, new in PATCHES:
        loop = _replace_once(loop, old, new, "run_group")
    kernel = _replace_once(kernel, "from numba import njit\n", "from numba import njit\n" + COUNTER, "kernel.py")
    start = kernel.index("def run_group(")
    kernel = kernel[:start] + loop + kernel[kernel.index("    return J, done", start):]
    (slam / "kernel.py").write_text(kernel)
    state = _replace_once((slam / "state.py").read_text(), '"proposal_cov"))', '"proposal_cov", "prof"))',
                          "state.py")
    (slam / "state.py").write_text(state)
    filt = _replace_once((slam / "filter.py").read_text(), "proposal_cov=np.zeros((N, 6)))",
                         "proposal_cov=np.zeros((N, 6)), prof=PHASE_CYCLES)", "filter.py")
    filt = _replace_once(filt, "RECORD_FIELDS = state.RECORD_FIELDS\n",
                         "RECORD_FIELDS = state.RECORD_FIELDS\nPHASE_CYCLES = np.zeros(8, dtype=np.int64)\n",
                         "filter.py")
    (slam / "filter.py").write_text(filt)
    return root


#: What both children start with: the package's imports, its kernels loaded, and ``configuration``,
#: a workload's ExperimentConfig (``variants="DYNAMIC"``: the dynamic study's methods).
CHILD_SETUP = r'''
import json, os, sys
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.slam import filter as F
from fastslam_lite.study.dynamic import DYNAMIC_METHODS
F.warm_up()
def configuration(kw):
    return ExperimentConfig(**dict(kw, variants=list(DYNAMIC_METHODS)) if kw.get("variants") == "DYNAMIC" else kw)
'''

CHILD = CHILD_SETUP + r'''
out = []
for label, kw in json.loads(sys.argv[1]):
    config = configuration(kw)
    run_configuration(config)
    counting = hasattr(F, "PHASE_CYCLES")  # the instrumented copy only
    if counting:
        F.PHASE_CYCLES[:] = 0
    df = run_configuration(config)
    runs = df.groupby(["seed", "variant", "association"]).ngroups
    steps = config.particles * runs * int(df["step"].max())
    out.append({"label": label, "cycles": F.PHASE_CYCLES.tolist() if counting else [], "seconds": df.attrs["seconds"],
                "particle_steps": steps, "x_est": df["x_est"].to_numpy().tobytes().hex()})
print(json.dumps(out))
'''


def run_child(package_root: Path, workloads, cache: Path | None = None) -> list[dict]:
    """Run the workloads in a child importing the package under ``package_root``; its kernels
    compile into ``cache`` (default: numba's cache as this process has it, which holds the
    package's own compiled kernels)."""
    env = dict(os.environ, PYTHONPATH=str(package_root))
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(workloads)], capture_output=True, text=True,
                         env=env, cwd=package_root, check=False)
    if out.returncode:
        raise SystemExit(f"bench_profile: the child failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- the C library's share, by perf

#: The child of :func:`library_shares`: the workload (JSON in argv[1]) once untimed, then its filter
#: calls repeated, each between an ``enable`` and a ``disable`` sent to perf's control fifo (argv[2],
#: its acknowledgements in argv[3]), so that perf samples the engine calls alone.
PERF_CHILD = CHILD_SETUP + r'''
config = configuration(json.loads(sys.argv[1]))
ctl_path, ack_path, least = sys.argv[2], sys.argv[3], float(sys.argv[4])
run_configuration(config)
ctl, ack = open(ctl_path, "w"), open(ack_path)
def send(word):
    ctl.write(word + "\n"); ctl.flush(); ack.readline()
def engine(*args, **kwargs):
    send("enable")
    try:
        return F.run_batch(*args, **kwargs)
    finally:
        send("disable")
seconds, repeats = 0.0, 0
while seconds < least:
    seconds += run_configuration(config, engine=engine).attrs["seconds"]
    repeats += 1
print(json.dumps({"pid": os.getpid(), "seconds": seconds / repeats, "repeats": repeats}))
'''

#: The C library's functions the kernels call, as perf names them (glibc's ``__sin_fma`` etc.), by group.
LIBM_GROUPS = (("sin, cos", ("sin", "cos", "sincos")), ("atan2", ("atan2",)), ("exp", ("exp",)),
               ("log", ("log", "log1p")))


def _libm_group(symbol: str) -> str:
    """The :data:`LIBM_GROUPS` label of a libm symbol (``__ieee754_atan2_fma`` -> atan2), else 'other libm'."""
    core = symbol.removeprefix("__ieee754_").removeprefix("__w_").strip("_").split("@")[0].removesuffix("_fma")
    return next((label for label, names in LIBM_GROUPS if core in names), "other libm")


def _perf_shares(data: Path, tid: int) -> dict:
    """Shares of the samples of thread ``tid`` in ``data``: the compiled kernels (perf's ``[JIT]``),
    each :data:`LIBM_GROUPS` group, numpy's random generator, the interpreter and numpy (the engine's
    Python around its kernel calls) and the rest."""
    out = subprocess.run(["perf", "report", "-i", str(data), "--stdio", "--no-children", "--sort", "dso,sym", "-q",
                          "--tid", str(tid), "-t", "\t", "--percent-limit", "0"], capture_output=True, text=True,
                         check=True).stdout
    return shares_from_report(out)


def shares_from_report(report: str) -> dict:
    """The shares of :func:`_perf_shares` from the text of ``perf report -t '\\t' --sort dso,sym``
    (lines ``percent%<TAB>dso<TAB>[.] symbol``), normalised to sum to 1."""
    shares: dict[str, float] = {}
    for line in report.splitlines():
        parts = [p.strip() for p in line.split("\t")]
        if len(parts) < 3 or not parts[0].endswith("%"):
            continue
        pct, dso, sym = float(parts[0][:-1]), parts[1], parts[2].removeprefix("[.] ").removeprefix("[k] ")
        if dso.startswith("[JIT]"):
            key = "kernels"
        elif dso.startswith("libm.so"):
            key = _libm_group(sym)
        elif "pcg64" in dso or "_generator" in dso:
            key = "random"
        elif dso.startswith("libpython") or "_multiarray_umath" in dso:
            key = "python"
        else:
            key = "other"
        shares[key] = shares.get(key, 0.0) + pct
    total = sum(shares.values())
    return {k: v / total for k, v in shares.items()} if total else {}


def library_shares(workloads, least: float) -> list[dict] | None:
    """For each workload, perf's shares of its filter calls (:data:`PERF_CHILD`, repeated for at
    least ``least`` seconds) and its filter seconds; None where perf cannot sample here (not
    installed, or ``kernel.perf_event_paranoid`` forbids it)."""
    if shutil.which("perf") is None:
        return None
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-perf-") as tmp:
        tmp = Path(tmp)
        for label, kw in workloads:
            ctl, ack, data = tmp / "ctl", tmp / "ack", tmp / "perf.data"
            for fifo in (ctl, ack):
                fifo.unlink(missing_ok=True)
                os.mkfifo(fifo)
            out = subprocess.run(["perf", "record", "-q", "-F", "2000", "-D", "-1", "--control",
                                  f"fifo:{ctl},{ack}", "-o", str(data), "--", sys.executable, "-c", PERF_CHILD,
                                  json.dumps(kw), str(ctl), str(ack), str(least)],
                                 capture_output=True, text=True, env=C.child_env(), check=False)
            if out.returncode:
                print(f"bench_profile: perf record failed, no library shares:\n{out.stderr[-2000:]}", file=sys.stderr)
                return None
            child = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append({"label": label, **child, "shares": _perf_shares(data, child["pid"])})
    return rows


def library_table(rows: list[dict]) -> str:
    """The section's second table: the shares of :func:`library_shares` and the filter's time if the
    C library's calls cost nothing (a bound on any faster function of the kernels' own)."""
    groups = [label for label, _ in LIBM_GROUPS] + ["other libm"]
    table = []
    for r in rows:
        sh = r["shares"]
        trig, libm = sh.get("sin, cos", 0.0), sum(sh.get(g, 0.0) for g in groups)
        row = {"workload": r["label"], "seconds": r["seconds"], "repeats": r["repeats"], "libm": f"{100 * libm:.1f} %",
               "free_trig": r["seconds"] * (1 - trig), "free_libm": r["seconds"] * (1 - libm)}
        row.update({g: f"{100 * sh.get(g, 0.0):.1f} %" for g in ("kernels", *groups, "random", "python", "other")})
        table.append(row)
    columns = ([("workload", "workload"), ("seconds", "filter s"), ("repeats", "repeats"), ("kernels", "kernels"),
                ("libm", "libm")] + [(g, g) for g in groups]
               + [("random", "numpy's generator"), ("python", "Python, numpy"), ("other", "other"),
                  ("free_trig", "s if sin, cos cost nothing"), ("free_libm", "s if all libm cost nothing")])
    return C.md_table(table, columns)


def library_section(library: list[dict] | None, least: float) -> str:
    """The second part of the section: what the C library's functions cost (or why it is not
    measured); ``least``: the seconds each workload's filter calls were repeated for."""
    if library is None:
        return "\nperf could not sample on this machine: no shares of the C library's functions.\n"
    return ("\nThe C library's share (perf, sampling each workload's filter calls alone, 2,000 samples/s of the "
            f"main thread; the calls repeated for at least {least:g} s): *kernels* is the compiled code itself, "
            "*libm* glibc's functions it calls, *numpy's generator* the bit generator behind the noise and "
            "resampling draws, *Python, numpy* the engine's code around its kernel calls.  The last two columns "
            "bound what faster functions of the kernels' own (shared with the oracle, one re-baseline of every "
            "table) could give: the filter's time if those calls cost nothing.\n\n" + library_table(library))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny cases; printed, nothing written")
    args = ap.parse_args(argv)
    workloads = [(label, dict(kw, seeds=1, particles=8, laps=2, landmarks=25) if args.quick else kw)
                 for label, kw in WORKLOADS]
    info = C.machine_info()
    tic = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-profile-") as tmp:
        tmp = Path(tmp)
        copy = instrumented_copy(tmp / "copy")
        counted = run_child(copy, workloads, tmp / "numba-copy")
        plain = run_child(HERE.parent, workloads)
        C.sample_load()
    least = 0.2 if args.quick else 3.0
    library = library_shares(workloads, least)
    C.sample_load()
    same = all(a["x_est"] == b["x_est"] for a, b in zip(counted, plain))
    rows = []
    for c, p in zip(counted, plain):
        total = sum(c["cycles"])
        row = {"workload": c["label"], "cycles": f"{total / c['particle_steps']:.0f}",
               "us": f"{p['seconds'] / c['particle_steps'] * 1e6:.3f}"}
        row.update({ph: f"{100 * x / total:.1f} %" for ph, x in zip(PHASES, c["cycles"])})
        rows.append(row)
    columns = [("workload", "workload"), ("cycles", "cycles / particle-step"),
               ("us", "µs / particle-step (package, uninstrumented)")] + [(ph, ph) for ph in PHASES]
    body = (f"## Where the kernel's time goes (`bench_profile.py`)\n\n{C.machine_header(info)}\n\n"
            f"Took {time.perf_counter() - tic:.0f} s.  Shares of the cycles counted between the phases of "
            "`kernel.run_group` (an instrumented copy of the package; see the script's docstring), one counted run "
            "after one untimed run; the µs column is the package's own filter time in a second process.  "
            f"The instrumented copy gave the package's numbers bit for bit: **{'yes' if same else 'NO'}**.\n\n"
            + C.md_table(rows, columns) + "\n" + library_section(library, least))
    print(body)
    if not same:
        print("bench_profile: the instrumented copy's numbers differ from the package's", file=sys.stderr)
        return 1
    if not args.quick:
        print(f"wrote {C.write_section('bench_profile', body)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
