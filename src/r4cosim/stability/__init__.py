"""Linearized stability checks of the 10 kHz loop: ``r4 stability``.

From the plant FMU (not a hand-written copy of its equations) to poles, margins and maps, each
verdict backed by a second route. The package, by concept:

====================  ==============================================================================
``rest``              the rest point both routes use (tau* = H^T F*, every other state at rest)
``plant_me``          Model Exchange route: directional derivatives (FMI 2 and 3)
``plant_cs``          co-simulation route: finite differences through saved FMU states (FMI 2 and 3)
``linearize``         :func:`linearize_plant` (either route) and the ZOH :func:`discretize`
``loop``              the discrete loop of each law as the host runs it, delay line, loop transfers
``hidden``            poles of states no input reaches or no output sees, set aside (never an unstable one)
``margins``           disk, gain, phase margins (stable loops only)
``theorem``           Theorem 1 of the paper for the adaptive law: conditions and conclusion
``analysis``          :func:`analyze`: one verdict, the other route as a cross-check
``controller_check``  the linear controller model against the host's controller step
``verify``            ``--verify``: the verdict against co-simulations through the host, from the rest
``maps``              :func:`stability_map`: the workspace and the (Kp, Kd) plane
``command``           the ``r4 stability`` command line and its report
====================  ==============================================================================
"""

from r4cosim.stability.common import H_S, HOME
from r4cosim.stability.linearize import linearize_plant, discretize
from r4cosim.stability.loop import (LinearController, pid_core, controller_model, delay_block, closed_loop,
                                    loop_transfers, closed_loop_matrix, spectral_radius, delay_margin_samples)
from r4cosim.stability.hidden import hidden_modes
from r4cosim.stability.margins import disk_margin, axis_margins
from r4cosim.stability.theorem import theorem1, meq_derivative_norm
from r4cosim.stability.analysis import analyze
from r4cosim.stability.maps import stability_map, workspace_grid
from r4cosim.stability.command import register, format_report

__all__ = ["H_S", "HOME", "linearize_plant", "discretize", "LinearController", "pid_core", "controller_model",
           "delay_block", "closed_loop", "loop_transfers", "closed_loop_matrix", "spectral_radius",
           "delay_margin_samples", "hidden_modes", "disk_margin", "axis_margins", "theorem1",
           "meq_derivative_norm", "analyze", "stability_map", "workspace_grid", "register", "format_report"]
