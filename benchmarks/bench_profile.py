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

Workloads: the rows 1 and 2 of ``bench.py`` (one run, N = 100 x 25 landmarks; one thesis
configuration, 4 variants x 10 seeds at 50 landmarks), and one dynamic-study configuration
(environment 5, 75 landmarks, ``vanish``, the six methods, 3 seeds) with known and with unknown
association, for each proposal.  Each is run once untimed, then once counted.

    .venv/bin/python benchmarks/bench_profile.py          # about 3 minutes (one compilation); writes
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


CHILD = r'''
import json, sys
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.slam import filter as F
from fastslam_lite.study.dynamic import DYNAMIC_METHODS
F.warm_up()
out = []
for label, kw in json.loads(sys.argv[1]):
    if kw.get("variants") == "DYNAMIC":
        kw["variants"] = list(DYNAMIC_METHODS)
    config = ExperimentConfig(**kw)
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
            + C.md_table(rows, columns) + "\n")
    print(body)
    if not same:
        print("bench_profile: the instrumented copy's numbers differ from the package's", file=sys.stderr)
        return 1
    if not args.quick:
        print(f"wrote {C.write_section('bench_profile', body)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
