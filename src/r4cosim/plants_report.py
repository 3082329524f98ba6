"""Two (or more) plants beside the paper: one markdown table of RMSEs per experiment cell.

``compare_plants(results_by_plant, paper)`` takes the results of :func:`r4cosim.reproduce.reproduce`
(or of ``results.json``) for each plant, keyed by the plant's name (``{"simplified": res_s,
"highfidelity": res_h}``), and the paper's numbers (``paper_results.json`` as loaded by
:func:`r4cosim.reproduce.paper_results`, or its ``experiments`` list, or a dict by experiment id).
It returns markdown: the paper's cells first (experiment, controller, paper RMSE, one RMSE column
per plant, then the ratio of each plant's RMSE to the paper's), then our extra cells, then the
claims (reproduced or not) side by side. Nothing here runs a simulation.

Command line: ``python -m r4cosim.plants_report NAME=results.json [NAME=results.json ...]``.
"""

from __future__ import annotations

import json
import math
import sys

__all__ = ["compare_plants", "main"]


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


def _cells(results) -> dict:
    """(experiment, controller) -> rmse_mm (None if the run did not complete)."""
    out = {}
    for c in results.get("cells", []):
        m = c.get("metrics") or {}
        r = m.get("rmse_mm") if c.get("completed", True) else None
        out[(c["experiment"], c["controller"])] = r
    return out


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
    L = ["## Plants beside the paper (RMSE, eqs. 45-46)", "",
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
            claims.setdefault(c.get("claim") or c.get("text") or c.get("id"), {})[n] = c.get("reproduced")
    if claims:
        head3 = ["claim"] + names
        L += ["", "### The paper's claims on each plant", "",
              "| " + " | ".join(head3) + " |", "|" + "---|" * len(head3)]
        for text, by in claims.items():
            cells = []
            for n in names:
                v = by.get(n)
                cells.append("-" if v is None else ("yes" if v is True else ("no" if v is False else str(v))))
            L.append("| " + " | ".join([str(text)] + cells) + " |")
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
    from r4cosim.reproduce import paper_results
    sys.stdout.write(compare_plants(res, paper_results()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
