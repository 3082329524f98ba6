"""Two (or more) plants beside the paper: markdown tables of RMSEs and claims per plant.

``compare_plants(results_by_plant, paper)`` takes the results of :func:`r4cosim.reproduce.reproduce`
(or of ``results.json``) for each plant, keyed by the plant's name (``{"simplified": res_s,
"highfidelity": res_h}``), and the paper's numbers (``paper_results.json`` as loaded by
:func:`r4cosim.paper.paper_results`, or its ``experiments`` list, or a dict by experiment id).
It returns markdown: the paper's cells first (experiment, controller, paper RMSE, one RMSE column
per plant, then the ratio of each plant's RMSE to the paper's), then our extra cells, then the
claims side by side, each with its direction and magnitude grade. The RMSE is the one of the
robot's own measurement (``rmse_mm_measured``: forward kinematics of the encoders with the
nominal geometry) when the results have it, as the paper's are; else the true position's.
Nothing here runs a simulation.

``claims_table(claims, robustness=None)`` gives one plant's claims table (the report's).

Command line: ``python -m r4cosim.plants_report NAME=results.json [NAME=results.json ...]``.
"""

from __future__ import annotations

import json
import math
import sys

__all__ = ["compare_plants", "claims_table", "grade_text", "main"]


def _paper_by_id(paper) -> dict:
    if paper is None:
        return {}
    if isinstance(paper, dict) and "experiments" in paper:
        paper = paper["experiments"]
    if isinstance(paper, list):
        return {e["id"]: e for e in paper}
    return dict(paper)


def _fmt(x, nd=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{nd}g}"


def _rmse(m):
    r = m.get("rmse_mm_measured")
    return m.get("rmse_mm") if r is None else r


def _cells(results) -> dict:
    """(experiment, controller) -> graded RMSE (None if the run did not complete)."""
    out = {}
    for c in results.get("cells", []):
        m = c.get("metrics") or {}
        out[(c["experiment"], c["controller"])] = _rmse(m) if c.get("completed", True) else None
    return out


def grade_text(c) -> tuple[str, str]:
    """(direction, magnitude) of one claim as short text: 'yes' / 'no' / 'not evaluated', and
    'ours / paper = ratio x (within 2x)' or '-'."""
    rep = c.get("direction", c.get("reproduced"))
    if not c.get("evaluated", True):
        d = "not evaluated"
    else:
        d = "-" if rep is None else ("yes" if rep else "no")
    m = c.get("magnitude")
    if not m:
        return d, "-"
    case = f" ({m['case']}, the farther case)" if m.get("case") else ""
    return d, (f"{_fmt(m['ours'])} / {_fmt(m['paper'])} = {_fmt(m['ratio'])} x, "
               f"{'within' if m['within_2x'] else 'NOT within'} 2x{case}")


def claims_table(claims, robustness=None) -> list[str]:
    """Markdown lines: claim, direction, magnitude (and the robustness fraction when given)."""
    rc = (robustness or {}).get("claims", {})
    head = "| claim | direction | magnitude (ours / paper) |" + (" holds on plausible plants (95 % CI) |" if rc else "")
    L = [head, "|---|---|---|" + ("---|" if rc else "")]
    for c in claims:
        d, m = grade_text(c)
        row = f"| {c['claim']} | {d} | {m} |"
        if rc:
            r = rc.get(c["id"])
            row += (f" {100 * r['fraction_holds']:.0f} % [{100 * r['ci95'][0]:.0f}, {100 * r['ci95'][1]:.0f}] of "
                    f"{r['samples']} |" if r else " not studied |")
        L.append(row)
    return L


def compare_plants(results_by_plant: dict, paper) -> str:
    """Markdown table: experiment, controller, paper RMSE, each plant's RMSE, each plant's ratio to
    the paper (for the paper's cells), then the extra cells and the claims of each plant."""
    if not results_by_plant:
        raise ValueError("compare_plants needs the results of at least one plant")
    names = list(results_by_plant)
    per = {n: _cells(results_by_plant[n]) for n in names}
    pap = _paper_by_id(paper)
    order = []
    for n in names:
        for key in per[n]:
            if key not in order:
                order.append(key)

    def paper_rmse(exp, ctrl):
        e = pap.get(exp)
        if not e:
            return None
        return (e.get("results", {}).get(ctrl) or {}).get("rmse_mm")

    paper_keys = [k for k in order if paper_rmse(*k) is not None]
    other_keys = [k for k in order if k not in paper_keys]

    head = ["experiment", "controller", "paper RMSE (mm)"] + [f"{n} RMSE (mm)" for n in names] + \
           [f"{n} / paper" for n in names]
    L = ["## Plants beside the paper (RMSE of the measured position, eqs. 45-46)", "",
         "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for exp, ctrl in paper_keys:
        p = paper_rmse(exp, ctrl)
        vals = [per[n].get((exp, ctrl)) for n in names]
        ratios = [(v / p) if (v is not None and p) else None for v in vals]
        L.append("| " + " | ".join([exp, ctrl, _fmt(p)] + [_fmt(v, 4) for v in vals] +
                                   [_fmt(r, 3) + ("" if r is None else " x") for r in ratios]) + " |")
    within = []
    for n in names:
        rs = [per[n].get(k) / paper_rmse(*k) for k in paper_keys if per[n].get(k) is not None]
        if rs:
            k2 = sum(1 for r in rs if 0.5 <= r <= 2.0)
            within.append(f"{n}: {k2} of {len(rs)} paper cells within a factor of 2 of the robot")
    if within:
        L += ["", "; ".join(within) + "."]
    if other_keys:
        head2 = ["experiment", "controller"] + [f"{n} RMSE (mm)" for n in names]
        L += ["", "### Our extra cells (not in the paper)", "",
              "| " + " | ".join(head2) + " |", "|" + "---|" * len(head2)]
        for exp, ctrl in other_keys:
            L.append("| " + " | ".join([exp, ctrl] + [_fmt(per[n].get((exp, ctrl)), 4) for n in names]) + " |")
    claims = {}
    for n in names:
        for c in results_by_plant[n].get("claims", []) or []:
            claims.setdefault(c.get("claim") or c.get("text") or c.get("id"), {})[n] = c
    if claims:
        head3 = ["claim"] + [f"{n}: direction" for n in names] + [f"{n}: magnitude" for n in names]
        L += ["", "### The paper's claims on each plant", "",
              "| " + " | ".join(head3) + " |", "|" + "---|" * len(head3)]
        for text, by in claims.items():
            g = {n: grade_text(by[n]) if n in by else ("-", "-") for n in names}
            L.append("| " + " | ".join([str(text)] + [g[n][0] for n in names] + [g[n][1] for n in names]) + " |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print("usage: python -m r4cosim.plants_report NAME=results.json [NAME=results.json ...]", file=sys.stderr)
        return 2
    res = {}
    for a in argv:
        name, sep, path = a.partition("=")
        if not sep:
            print(f"error: '{a}' is not NAME=results.json", file=sys.stderr)
            return 2
        try:
            with open(path, encoding="utf-8") as f:
                res[name] = json.load(f)
        except (OSError, ValueError) as e:
            print(f"error: cannot read {path}: {e}", file=sys.stderr)
            return 1
    from r4cosim.paper import paper_results
    sys.stdout.write(compare_plants(res, paper_results()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
