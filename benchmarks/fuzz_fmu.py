"""The plant FMUs under AddressSanitizer + UndefinedBehaviorSanitizer, driven by long random
sequences of FMI 2 calls (the slow version of tests/test_hardening.py).

    python benchmarks/fuzz_fmu.py                    # every model, 5 seeds x 1e5 calls, + leak loops
    python benchmarks/fuzz_fmu.py --calls 1000000 --seeds 3 --model R4Simplified

Each model is built with ``build_fmu(..., cflags_extra=("-fsanitize=address,undefined",
"-fno-omit-frame-pointer", "-g", "-fno-sanitize-recover=undefined"))`` into a temporary folder;
the driver ``tests/fuzz/fuzz_fmi2.c`` (compiled with the same sanitizers) dlopens its binary and
makes random calls over up to 4 instances: right and wrong states, random value references and
sizes, NaN / inf / huge / denormal / random-bit values, NULL instance, arrays, names, GUID and
callbacks, FMU states taken, restored and freed (see the driver's header). Then 2000
instantiate/initialize/step/free cycles and 50 simultaneous instances with LeakSanitizer on.
Exit code 1 on any sanitizer report, crash, timeout or FMU allocation left unfreed.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fuzz.tools import build_fuzz_driver, run_fuzz, sanitized_fmu, sanitizer_findings  # noqa: E402


def main(argv=None):
    from r4cosim.fmu.build import MODELS
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="all", help=f"one of {', '.join(MODELS)} or all (default)")
    ap.add_argument("--calls", type=int, default=100_000, help="FMI calls per seed (default 1e5)")
    ap.add_argument("--seeds", type=int, default=5, help="number of random sequences (default 5)")
    ap.add_argument("--timeout", type=float, default=1800, help="seconds per driver run")
    args = ap.parse_args(argv)
    models = MODELS if args.model == "all" else (args.model,)
    failed = False
    with tempfile.TemporaryDirectory(prefix="r4fuzz_build_") as tmp:
        driver = build_fuzz_driver(tmp)
        for model in models:
            t0 = time.perf_counter()
            try:
                fmu = sanitized_fmu(Path(tmp) / model, model)
            except Exception as e:  # noqa: BLE001 - a model that does not build is reported, not fuzzed
                print(f"{model}: sanitized build failed: {str(e).splitlines()[0]}")
                failed = True
                continue
            print(f"{model}: built with ASan + UBSan in {time.perf_counter() - t0:.1f} s ({fmu})")
            jobs = [("fuzz", args.calls, s) for s in range(1, args.seeds + 1)] + [("cycles", 2000, 1), ("many", 50, 1)]
            for mode, n, seed in jobs:
                t0 = time.perf_counter()
                try:
                    rc, out, err, rep = run_fuzz(driver, fmu, mode, n, seed, timeout=args.timeout)
                except Exception as e:  # noqa: BLE001 - timeout
                    print(f"  {mode:6s} n={n} seed={seed}: FAILED ({type(e).__name__}: {e})")
                    failed = True
                    continue
                findings = sanitizer_findings(err)
                ok = rc == 0 and not findings and rep.get("live_allocs") == "0"
                failed |= not ok
                print(f"  {mode:6s} n={n:<8d} seed={seed}: {'ok ' if ok else 'FAILED'} calls={rep.get('calls')} "
                      f"(ok {rep.get('ok')}, discard {rep.get('discard')}, error {rep.get('error')}, "
                      f"fatal {rep.get('fatal')}), successful steps {rep.get('steps_ok')}, "
                      f"FMU messages {rep.get('log_messages')}, live allocations {rep.get('live_allocs')}, "
                      f"sanitizer reports {len(findings)}, {time.perf_counter() - t0:.1f} s")
                if not ok:
                    print("    rc", rc, "\n    " + "\n    ".join((findings or err.splitlines())[-20:]))
    print("FAILED" if failed else "no sanitizer report, no crash, no leak")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
