"""Timing of ``r4 stability``: one analysis per controller and plant, and the default map.

    python benchmarks/bench_stability.py [--map]

Prints one line per case (wall time in s and the headline numbers); nothing is asserted.
"""

import sys
import time

from r4cosim import stability as st


def main(argv):
    for plant in ("simplified", "highfidelity"):
        for c in ("pid", "ff", "adaptive", "joint-pid"):
            t = time.perf_counter()
            r = st.analyze(c, plant, theorem=False)
            print(f"{plant:<13} {c:<10} {time.perf_counter() - t:6.2f} s  stable {r['stable']}  "
                  f"rho {r['spectral_radius']:.7f}  disk {r['disk_margin']:.4f}  GM {r['gain_margin_db']:.2f} dB  "
                  f"PM {r['phase_margin_deg']:.2f} deg  delay margin {r['delay_margin_samples']}")
    t = time.perf_counter()
    st.theorem1()
    print(f"theorem1 {time.perf_counter() - t:.2f} s")
    if "--map" in argv:
        t = time.perf_counter()
        m = st.stability_map("pid", "simplified")
        print(f"map (7x7x3, {m['n_points']} points, 31x31 gains) {time.perf_counter() - t:.2f} s; worst {m['worst']}")


if __name__ == "__main__":
    main(sys.argv[1:])
