"""Cost of one 0.1 ms plant step of a plant FMU (R4Simplified by default; target: doStep < 1 us).

    python benchmarks/bench_dostep.py [--fmu PATH] [--steps N] [--baseline PATH] [--repeats R]

1. A small C driver (written to a temporary folder, compiled with cc -O2) dlopens the FMU's
   shared library and times N steps of (a) a closed loop set tau[1..4] + fmi2DoStep +
   get q[1..4], w[1..4] with a joint PD around a moving reference (the plate moves, so no
   step is trivial), and (b) the same loop without fmi2DoStep; doStep = (a) - (b).
2. The same closed loop from Python through ctypes with preallocated arrays (fmpy's raw
   functions), for reference.
3. With ``--baseline PATH`` (the same model built from other sources, e.g. an older commit): the
   C driver on both FMUs, interleaved, best of ``--repeats``, and the ratio of their doStep costs
   (a ratio measured in one run: the machine is shared and noisy).
Prints a table in microseconds per step. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DRIVER = r"""
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fmi2FunctionTypes.h"

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...)
{ (void)e; (void)c; fprintf(stderr, "[%s %d] %s\n", n, (int)s, m); }

static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
/* CPU time of this process: on a shared machine the time other processes take is not counted */
static double cpu(void) { struct timespec t; clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }

#define LOAD(name) fmi2##name##TYPE *name = (fmi2##name##TYPE *)dlsym(h, "fmi2" #name); \
    if (!name) { fprintf(stderr, "missing fmi2" #name "\n"); return 2; }

int main(int argc, char **argv)
{
    const char *so = argv[1], *guid = argv[2];
    long n = atol(argv[3]), k;
    unsigned vt[4], vq[4], vw[4];
    int i;
    for (i = 0; i < 4; i++) { vt[i] = (unsigned)atoi(argv[4 + i]); vq[i] = (unsigned)atoi(argv[8 + i]); vw[i] = (unsigned)atoi(argv[12 + i]); }
    void *h = dlopen(so, RTLD_NOW | RTLD_LOCAL);
    if (!h) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    LOAD(Instantiate) LOAD(SetupExperiment) LOAD(EnterInitializationMode) LOAD(ExitInitializationMode)
    LOAD(SetReal) LOAD(GetReal) LOAD(DoStep) LOAD(FreeInstance) LOAD(Reset)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = Instantiate("bench", fmi2CoSimulation, guid, "", &cb, fmi2False, fmi2False);
    if (!c) return 3;
    const double hstep = 1e-4;
    double tau[4] = {0, 0, 0, 0}, q[4], w[4], q0[4], t0, t1, t2, t_loop0, c0, c1, c2, c3;
    /* (a) closed loop: joint PD around q0_i + 0.05 sin(2 pi 2 t + i pi/2) (the plate circles):
     * set tau(4), doStep, get q(4), w(4) */
    SetupExperiment(c, fmi2False, 0, 0, fmi2False, 0); EnterInitializationMode(c); ExitInitializationMode(c);
    GetReal(c, vq, 4, q0);
    GetReal(c, vw, 4, w);
    for (i = 0; i < 4; i++) q[i] = q0[i];
    t0 = now();
    c0 = cpu();
    for (k = 0; k < n; k++) {
        for (i = 0; i < 4; i++)
            tau[i] = 200.0 * (q0[i] + 0.05 * sin(2 * M_PI * 2.0 * k * hstep + i * M_PI / 2) - q[i]) - 2.0 * w[i];
        SetReal(c, vt, 4, tau);
        if (DoStep(c, k * hstep, hstep, fmi2True) != fmi2OK) return 5;
        GetReal(c, vq, 4, q);
        GetReal(c, vw, 4, w);
    }
    t1 = now();
    c1 = cpu();
    /* (b) the same loop without fmi2DoStep: the cost of the controller arithmetic, set and get */
    t_loop0 = now();
    c2 = cpu();
    for (k = 0; k < n; k++) {
        for (i = 0; i < 4; i++)
            tau[i] = 200.0 * (q0[i] + 0.05 * sin(2 * M_PI * 2.0 * k * hstep + i * M_PI / 2) - q[i]) - 2.0 * w[i];
        SetReal(c, vt, 4, tau);
        GetReal(c, vq, 4, q);
        GetReal(c, vw, 4, w);
    }
    t2 = now();
    c3 = cpu();
    printf("%.6f %.6f %.9f %.6f %.6f\n", (t1 - t0) / n * 1e6, (t2 - t_loop0) / n * 1e6, w[0], (c1 - c0) / n * 1e6,
           (c3 - c2) / n * 1e6);
    (void)Reset;
    FreeInstance(c);
    return 0;
}
"""


def c_driver(fmu, steps, cpu_time=False):
    """(loop, loop without doStep) in us per step: wall clock, or with ``cpu_time`` the process's CPU
    time (robust to other processes on a shared machine; used for the --baseline ratio)."""
    from fmpy import extract, read_model_description
    from r4cosim.fmu.build import fmi_include_dir
    md = read_model_description(str(fmu))
    v = {x.name: x.valueReference for x in md.modelVariables}
    d = Path(extract(str(fmu)))
    so = d / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    with tempfile.TemporaryDirectory() as tmp:
        src, exe = Path(tmp) / "drv.c", Path(tmp) / "drv"
        src.write_text(DRIVER)
        subprocess.run(["cc", "-O2", "-std=gnu99", "-I", str(fmi_include_dir()), str(src), "-o", str(exe), "-ldl",
                        "-lm"], check=True)
        args = [str(exe), str(so), md.guid, str(steps)]
        args += [str(v[f"tau[{i}]"]) for i in range(1, 5)] + [str(v[f"q[{i}]"]) for i in range(1, 5)]
        args += [str(v[f"w[{i}]"]) for i in range(1, 5)]
        out = subprocess.run(args, capture_output=True, text=True, check=True).stdout.split()
    if float(out[2]) == 0.0:
        raise RuntimeError("the benchmark's plate did not move: the timing would be meaningless")
    if cpu_time:
        return float(out[3]), float(out[4])
    return float(out[0]), float(out[1])


def python_ctypes(fmu, steps):
    from r4cosim.fmu.testing import open_instance
    s = open_instance(fmu)
    dll, comp = s.fmu.dll, s.fmu.component
    vt = (ctypes.c_uint * 4)(*s.refs(*[f"tau[{i}]" for i in range(1, 5)]))
    vq = (ctypes.c_uint * 4)(*s.refs(*[f"q[{i}]" for i in range(1, 5)]))
    vw = (ctypes.c_uint * 4)(*s.refs(*[f"w[{i}]" for i in range(1, 5)]))
    tau, q, w = (ctypes.c_double * 4)(), (ctypes.c_double * 4)(), (ctypes.c_double * 4)()
    set_real, get_real, do_step = dll.fmi2SetReal, dll.fmi2GetReal, dll.fmi2DoStep
    get_real(comp, vq, 4, q)
    q0 = list(q)
    h = 1e-4
    t0 = time.perf_counter()
    for k in range(steps):
        for i in range(4):
            tau[i] = 200.0 * (q0[i] + 0.05 * math.sin(2 * math.pi * 2.0 * k * h + i * math.pi / 2) - q[i]) - 2.0 * w[i]
        set_real(comp, vt, 4, tau)
        do_step(comp, k * h, h, 1)
        get_real(comp, vq, 4, q)
        get_real(comp, vw, 4, w)
    return (time.perf_counter() - t0) / steps * 1e6


def compare(fmu, baseline, steps, repeats):
    """doStep of ``fmu`` against ``baseline``, interleaved, best of ``repeats``."""
    from r4cosim.bench import interleaved

    def do_step(path):
        loop, no_step = c_driver(path, steps, cpu_time=True)
        return loop - no_step
    best = {k: min(v) for k, v in interleaved({"fmu": lambda: do_step(fmu), "baseline": lambda: do_step(baseline)},
                                              repeats).items()}
    print(f"fmi2DoStep, best of {repeats} interleaved runs of {steps} steps (C driver, joint PD closed loop; "
          "process CPU time)")
    print(f"{'FMU':10s} {'us/step':>8s}  path")
    print(f"{'this':10s} {best['fmu']:8.3f}  {fmu}")
    print(f"{'baseline':10s} {best['baseline']:8.3f}  {baseline}")
    print(f"ratio this / baseline: {best['fmu'] / best['baseline']:.3f}")
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fmu", default=None, help="FMU to time (default: build / reuse with ensure_fmu)")
    p.add_argument("--steps", type=int, default=1_000_000, help="steps of the C driver (default 1e6)")
    p.add_argument("--baseline", default=None, help="another build of the same model to compare with")
    p.add_argument("--repeats", type=int, default=5, help="interleaved repeats with --baseline (best of)")
    args = p.parse_args(argv)
    if args.fmu is None:
        from r4cosim.fmu.build import ensure_fmu
        args.fmu = ensure_fmu()
    if args.baseline is not None:
        return compare(args.fmu, args.baseline, args.steps, args.repeats)
    loop, no_step = c_driver(args.fmu, args.steps)
    py = python_ctypes(args.fmu, max(20_000, args.steps // 50))
    print(f"R4Simplified, one 0.1 ms step = one RK4 step (h_internal 1e-4 s); {args.steps} steps in C")
    print(f"{'case':58s} {'us/step':>8s}")
    alone = loop - no_step
    print(f"{'C driver: set tau(4) + fmi2DoStep + get q(4), w(4), joint PD':58s} {loop:8.3f}")
    print(f"{'C driver: the same loop without fmi2DoStep':58s} {no_step:8.3f}")
    print(f"{'=> fmi2DoStep (difference)':58s} {alone:8.3f}")
    print(f"{'Python ctypes, preallocated arrays: same loop':58s} {py:8.3f}")
    print("target: fmi2DoStep < 1 us" + ("  -> met" if alone < 1.0 else "  -> NOT met"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
