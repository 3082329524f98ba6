"""Variables of the R4HighFidelity plant: the single source of its modelDescription.xml and of
the generated C header ``R4HighFidelity_vars.h``.

It has every variable of R4Simplified under the same name and value reference (the plant
contract, and every host command, work unchanged), plus

- per-effect switches (Integer parameters, 0 = off, 1 = on): ``gravity_on``, ``rod_forearms``,
  ``friction_on``, ``geometry_errors_on``, ``drive_on``, ``quantization_on``; with all of
  them 0 the plant is R4Simplified (a test checks 1e-9 m over 1 s);
- the parameters of each effect (SI, documented below and in README.md of this folder);
- 4 more continuous states: the drive's torque (current loop) ``tau_m[1..4]``;
- diagnostic outputs: the true arm angles ``q_true``, energies and powers for power balances.

Value references: those of R4Simplified (1-165, the mechanical stops included), then states
60-67, diagnostics 70-83, switches 200-205, effect parameters 210-262. Its inputs start at 0 (the
default experiment is the fall onto the stops under gravity).
"""

import dataclasses
import importlib.util
import math
from pathlib import Path

from r4cosim.fmu.vartable import integer, real

MODEL_NAME = "R4HighFidelity"
DESCRIPTION = ("R4 parallel robot, higher-fidelity plant: eq. 1 of Sartori Natal et al. 2015 plus gravity, "
               "forearms as uniform rods (Lagrangian mass matrix in plate coordinates), viscous + smoothed "
               "Coulomb joint friction, per-leg geometry errors and encoder offsets, current-loop lag with "
               "back-EMF against the bus voltage, encoder quantization; each effect has an on/off switch; "
               "fixed-step RK4 inside")

RPM = 2.0 * math.pi / 60.0


def _simplified_variables():
    path = Path(__file__).resolve().parent.parent / "R4Simplified" / "variables.py"
    spec = importlib.util.spec_from_file_location("_r4simplified_variables_for_hf", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.VARIABLES


# descriptions that change meaning in this plant (names, value references, units do not)
_REDESCRIBE = {
    **{f"q[{i}]": (f"angle of arm {i} as encoder {i} reads it: true angle + dq0[{i}] (geometry_errors_on), "
                   "rounded to the nearest count (quantization_on); downward from horizontal")
       for i in range(1, 5)},
    **{f"tau[{i}]": (f"commanded torque of motor {i}, held over the step; the drive (drive_on) or the "
                     "envelope limits it") for i in range(1, 5)},
    **{f"tau_applied[{i}]": (f"torque motor {i} applies to its arm (after the drive / envelope, before "
                             "friction): co-simulation, the RK4-weighted mean over the last step; model "
                             "exchange, at the present state") for i in range(1, 5)},
    **{f"a[{k}]": (f"plate acceleration {ax} at the present state with the held torque (kinematic: the "
                   "second derivative of the plate position; gravity acts in the dynamics but is not added "
                   "as an accelerometer would)") for k, ax in enumerate("xyz", start=1)},
    "M_plate": ("plate mass at the plate (identified set 0.495 kg). rod_forearms = 0: 2 M_forearm are added "
                "to it (half of each forearm, eq. 1); rod_forearms = 1: the forearms are rods of their own"),
    "M_forearm": "mass of one forearm (Table II); a uniform rod when rod_forearms = 1",
    "tau_peak": ("motor peak torque, ETEL RTMB0140-100 (Sec. II-A); with drive_on it is the drive's peak "
                 "current times Kt"),
    "w_corner": "corner speed of the envelope (275 rpm); used only when drive_on = 0",
    "w_max": "maximum motor speed (550 rpm); used only when drive_on = 0 (then U_bus / Kt is the no-load speed)",
}


def _build():
    out = []
    for v in _simplified_variables():
        if v.name in _REDESCRIBE:
            v = dataclasses.replace(v, description=_REDESCRIBE[v.name])
        if v.causality == "input":   # no torque by default: the default experiment is the fall under gravity
            v = dataclasses.replace(v, start=0.0)
        out.append(v)
    _v = out.append

    # drive states (current loop), model-exchange derivatives
    for i in range(1, 5):
        _v(real(f"tau_m[{i}]", 59 + i, "local", "continuous", initial="exact", start=0.0, unit="N.m",
                description=f"torque of drive {i} (Kt times the current loop's current; continuous state); "
                            "constant 0 when drive_on = 0"))
    for i in range(1, 5):
        _v(real(f"der(tau_m[{i}])", 63 + i, "local", "continuous", initial="calculated", unit="N.m",
                description=f"derivative of tau_m[{i}] (N.m/s)", derivative_of=f"tau_m[{i}]"))

    # diagnostics
    for i in range(1, 5):
        _v(real(f"q_true[{i}]", 69 + i, "output", "continuous", initial="calculated", unit="rad",
                description=f"true angle of arm {i} (no encoder offset, no quantization)"))
    _v(real("E_kin", 80, "output", "continuous", initial="calculated", unit="N.m",
            description="kinetic energy of plate, payload, forearms and arms at the present state (J)"))
    _v(real("E_pot", 81, "output", "continuous", initial="calculated", unit="N.m",
            description="potential energy of gravity at the present state (J; 0 when gravity_on = 0; "
                        "zero at z = 0 and q = 0)"))
    _v(real("P_motor", 82, "output", "continuous", initial="calculated",
            description="motor power sum tau_applied[i] w[i] (W): co-simulation, the RK4-weighted mean over "
                        "the last step, so that P_motor * step = the work of the step"))
    _v(real("P_friction", 83, "output", "continuous", initial="calculated",
            description="power dissipated by joint friction sum tau_f[i] w[i] (W, >= 0): co-simulation, the "
                        "RK4-weighted mean over the last step"))

    # switches
    sw = [
        ("gravity_on", 200, "gravity (g = 9.81 m/s2, -z) on plate, payload, forearms and arms"),
        ("rod_forearms", 201, "forearms as uniform rods, KE = M_forearm/6 (|vA|^2 + vA.vB + |vB|^2); "
                              "0: half of each forearm at the plate, nothing at the elbow (eq. 1)"),
        ("friction_on", 202, "joint friction b_visc w + tau_c tanh(w / w_eps) per motor"),
        ("geometry_errors_on", 203, "built geometry: arm / forearm length offsets per leg, base radius offset, "
                                    "encoder zero offsets (the controllers keep the nominal geometry)"),
        ("drive_on", 204, "current loop as a first-order lag (tau_drive) and back-EMF against U_bus; "
                          "0: the envelope of tau_peak, w_corner, w_max on the commanded torque (R4Simplified)"),
        ("quantization_on", 205, "encoder quantization of q to 2 pi / counts_per_rev"),
    ]
    for name, vr, desc in sw:
        _v(integer(name, vr, "parameter", "tunable", initial="exact", start=1,
                   description=f"switch (0 off, 1 on): {desc}"))

    # effect parameters (units that vartable.UNITS lacks are given in the description, SI)
    kt_u_over_r = 127.0 * 550.0 / (550.0 - 275.0)  # voltage-limited stall torque: the line through 127 N.m at 275 rpm
    U_bus = 560.0
    Kt = U_bus / (550 * RPM)                        # no-load speed U_bus / Kt = 550 rpm
    R_w = Kt * U_bus / kt_u_over_r
    par = [
        ("g", 210, 9.81, "m/s2", "gravitational acceleration (along -z)"),
        ("M_arm", 211, 0.26, "kg", "mass of one arm (0.2 kg tube + 0.06 kg elbow fitting; with r_arm_com "
                                   "consistent with Table II's I_arm = 0.005 kg m2)"),
        ("r_arm_com", 212, 0.123, "m", "distance from the motor axis to the arm's centre of mass; the arm's "
                                       "gravity torque is M_arm g r_arm_com cos q"),
        ("b_visc", 213, math.sqrt(0.003 * 0.03), None, "viscous friction per motor, N.m.s/rad (iron losses and bearing drag of a direct-drive motor; median of the prior 0.003-0.03)"),
        ("tau_c", 214, math.sqrt(0.1 * 1.0), "N.m", "Coulomb friction per motor: bearing, seal and passive joints (direct drive: no gearbox); median of the prior 0.1-1 N.m"),
        ("w_eps", 215, 0.01, "rad/s", "speed scale of the smoothed Coulomb friction tau_c tanh(w / w_eps)"),
        ("drb", 216, 0.05e-3, "m", "base radius offset of the built robot (all legs); the median size of "
                                   "the prior's +-0.1 mm band"),
        ("tau_drive", 217, 1.0 / (2 * math.pi * math.sqrt(1000.0 * 3000.0)), "s", "current-loop time constant of the drives (bandwidth 1.73 kHz, median of the prior 1-3 kHz)"),
        ("Kt", 218, Kt, None, "N.m/A: motor torque constant = back-EMF constant (V.s/rad)"),
        ("R_winding", 219, R_w, None, "Ohm: winding resistance (phase-equivalent, DC model); with Kt and U_bus "
                                       "the voltage limit is tau <= Kt (U_bus - Kt w) / R_winding"),
        ("U_bus", 220, U_bus, None, "V: drive bus voltage (rectified 400 V AC)"),
        ("counts_per_rev", 221, 2.0 ** 20, None, "encoder counts per revolution (20 bit: interpolated "
                                                 "sin/cos encoder of a direct-drive motor)"),
    ]
    for name, vr, val, unit, desc in par:
        _v(real(name, vr, "parameter", "tunable", initial="exact", start=val, unit=unit, description=desc))
    # a built robot: each error has the median size of its tolerance band (half of +-0.3 mm, +-0.5 mrad),
    # with a fixed sign pattern (docs/robustness.md)
    dl_arm = (0.15e-3, -0.15e-3, 0.15e-3, -0.15e-3)
    dL_fore = (-0.15e-3, 0.15e-3, 0.15e-3, -0.15e-3)
    dq0 = (0.25e-3, -0.25e-3, 0.25e-3, -0.25e-3)
    for i in range(4):
        _v(real(f"dl_arm[{i + 1}]", 230 + i, "parameter", "tunable", initial="exact", start=dl_arm[i], unit="m",
                description=f"arm {i + 1} of the built robot is l_arm + dl_arm[{i + 1}] long"))
    for i in range(4):
        _v(real(f"dL_forearm[{i + 1}]", 240 + i, "parameter", "tunable", initial="exact", start=dL_fore[i], unit="m",
                description=f"forearm {i + 1} of the built robot is L_forearm + dL_forearm[{i + 1}] long"))
    for i in range(4):
        _v(real(f"dq0[{i + 1}]", 250 + i, "parameter", "tunable", initial="exact", start=dq0[i], unit="rad",
                description=f"encoder {i + 1} zero offset: q[{i + 1}] = true angle + dq0[{i + 1}]"))
    _v(real("w_noload", 260, "calculatedParameter", "tunable", initial="calculated", unit="rad/s",
            description="no-load speed of the drive U_bus / Kt (550 rpm by default)"))
    _v(real("tau_stall_voltage", 261, "calculatedParameter", "tunable", initial="calculated", unit="N.m",
            description="voltage-limited stall torque Kt U_bus / R_winding (the current limit tau_peak is lower)"))
    _v(real("w_corner_drive", 262, "calculatedParameter", "tunable", initial="calculated", unit="rad/s",
            description="speed where the voltage limit meets tau_peak: (1 - tau_peak / tau_stall_voltage) w_noload"))
    return out


VARIABLES = _build()
