"""Variables of the R4Simplified plant: the single source of modelDescription.xml and of the
generated C header ``R4Simplified_vars.h`` (value references and start values).

Value references are grouped by role (inputs 1-5, outputs 10-40, derivatives 50-55,
parameters 100-160); read them from modelDescription.xml by name, as the host does.

Parameter defaults are the ``identified`` set (docs/interpretation.md, The robot): Mtot = M_plate +
4 M_forearm / 2 = 0.625 kg (no payload), Itot = I_act + I_arm = 0.012 kg m2. The ``cad`` set
(Table II as printed) is M_plate = 0.2 kg, I_arm = 0.005 kg m2 (Mtot 0.33 kg, Itot 0.008 kg m2).
"""

import math

from r4cosim.fmu.vartable import integer, real

MODEL_NAME = "R4Simplified"
DESCRIPTION = ("R4 parallel robot, simplified dynamics of Sartori Natal et al. 2015 eq. 1 "
               "(plate translation, 4 Delta-type legs, no gravity or friction) with the motors' "
               "torque-speed envelope; fixed-step RK4 inside")

RPM = 2.0 * math.pi / 60.0

VARIABLES = []
_v = VARIABLES.append

# inputs. An importer that leaves an input unconnected (a default experiment) applies its start
# value: 2 N.m on motor 1 makes the default experiment show the plant (arm 1 swings down onto its
# lower stop at 0.24 s, bounces and comes to rest on it by 0.74 s, the plate 0.31 m off centre);
# a host sets all four torques every step.
for i in range(1, 5):
    _v(real(f"tau[{i}]", i, "input", "continuous", start=2.0 if i == 1 else 0.0, unit="N.m",
            description=f"commanded torque of motor {i}, held over the step; clipped by the envelope"
                        + ("; start 2 N.m: what an unconnected input applies (the default experiment)"
                           if i == 1 else "")))
_v(real("m_payload", 5, "input", "continuous", start=0.0, unit="kg",
        description="payload mass carried by the plate (>= 0); may change between steps"))

# outputs
for i in range(1, 5):
    _v(real(f"q[{i}]", 9 + i, "output", "continuous", initial="calculated", unit="rad",
            description=f"angle of arm {i}, measured downward from horizontal (elbow-out branch)"))
for i in range(1, 5):
    _v(real(f"w[{i}]", 13 + i, "output", "continuous", initial="calculated", unit="rad/s",
            description=f"speed of arm {i}, w = Jm v"))
for k, ax in enumerate("xyz", start=1):
    _v(real(f"x[{k}]", 19 + k, "output", "continuous", initial="calculated", unit="m",
            description=f"plate position {ax} (continuous state)"))
for k, ax in enumerate("xyz", start=1):
    _v(real(f"v[{k}]", 22 + k, "output", "continuous", initial="calculated", unit="m/s",
            description=f"plate velocity {ax} (continuous state)"))
for k, ax in enumerate("xyz", start=1):
    _v(real(f"a[{k}]", 25 + k, "output", "continuous", initial="calculated", unit="m/s2",
            description=f"plate acceleration {ax} from eq. 1 at the present state with the held "
                        "torque (kinematic; no gravity)"))
for i in range(1, 5):
    _v(real(f"tau_applied[{i}]", 29 + i, "output", "continuous", initial="calculated", unit="N.m",
            description=f"torque motor {i} applied after the envelope: co-simulation, the RK4-weighted "
                        "mean over the last step (power balance closes); model exchange, at the "
                        "present state"))
_v(integer("n_clipped", 40, "output", "discrete", initial="calculated",
           description="number of motors whose torque the envelope clipped in the last step "
                       "(in any RK4 stage)"))
for i in range(1, 5):
    _v(real(f"tau_stop[{i}]", 33 + i, "output", "continuous", initial="calculated", unit="N.m",
            description=f"torque of arm {i}'s mechanical stop on the arm (0 between q_stop_min and "
                        "q_stop_max): co-simulation, the RK4-weighted mean over the last step; model "
                        "exchange, at the present state"))
_v(real("P_stop", 38, "output", "continuous", initial="calculated", unit="W",
        description="power the mechanical stops take from the arms, -sum tau_stop[i] w[i] (spring and "
                    "damper, so it is negative while a compressed stop pushes back): co-simulation, the "
                    "RK4-weighted mean over the last step, so that P_stop * step = the stops' work"))
_v(integer("n_at_stop", 41, "output", "discrete", initial="calculated",
           description="number of arms in contact with a mechanical stop in the last step (in any RK4 stage)"))

# state derivatives (model exchange)
for k in range(1, 4):
    _v(real(f"der(x[{k}])", 49 + k, "local", "continuous", initial="calculated", unit="m/s",
            description=f"derivative of x[{k}]", derivative_of=f"x[{k}]"))
for k in range(1, 4):
    _v(real(f"der(v[{k}])", 52 + k, "local", "continuous", initial="calculated", unit="m/s2",
            description=f"derivative of v[{k}]", derivative_of=f"v[{k}]"))

# parameters
for k, (ax, x0) in enumerate(zip("xyz", (0.0, 0.0, -0.55)), start=1):
    _v(real(f"x_start[{k}]", 99 + k, "parameter", "fixed", initial="exact", start=x0, unit="m",
            description=f"initial plate position {ax} (plate at rest); home (0, 0, -0.55) m, Sec. IV"))
_par = [
    ("rb", 110, 0.135, "m", "base radius (Table I)"),
    ("rtp", 111, 0.05, "m", "traveling-plate radius (Table I)"),
    ("l_arm", 112, 0.2, "m", "arm length l (Table I)"),
    ("L_forearm", 113, 0.53, "m", "forearm length L (Table I)"),
    ("M_plate", 120, 0.495, "kg", "effective plate mass, identified set (Mtot = 0.625 kg without payload); "
                                  "cad set: 0.2 kg (Table II)"),
    ("M_forearm", 121, 0.065, "kg", "forearm mass, half of it at the plate (Table II)"),
    ("I_act", 122, 0.003, "kg.m2", "actuator inertia (Table II)"),
    ("I_arm", 123, 0.009, "kg.m2", "arm inertia, identified set (Itot = 0.012 kg m2, Table IV Kffa); "
                                   "cad set: 0.005 kg m2 (Table II)"),
    ("tau_peak", 130, 127.0, "N.m", "motor peak torque, ETEL RTMB0140-100 (Sec. II-A)"),
    ("w_corner", 131, 275 * RPM, "rad/s", "corner speed of the envelope: 275 rpm; full peak torque "
                                          "below it (interpretation, docs/interpretation.md)"),
    ("w_max", 132, 550 * RPM, "rad/s", "maximum motor speed: 550 rpm; no motoring torque above it "
                                       "(Sec. V-C)"),
]
for name, vr, val, unit, desc in _par:
    _v(real(name, vr, "parameter", "tunable", initial="exact", start=val, unit=unit, description=desc))
# mechanical stops (fmu/README.md: the reasoning behind these defaults)
_v(integer("stops_on", 160, "parameter", "tunable", initial="exact", start=1,
           description="switch (0 off, 1 on): each arm's mechanical stops at q_stop_min and q_stop_max, a "
                       "stiff spring-damper contact"))
_stops = [
    ("q_stop_min", 161, math.radians(-20.0), "rad", "upper mechanical stop of every arm: 20 deg above horizontal "
                                                     "(the arm cannot rise further towards the base)"),
    ("q_stop_max", 162, math.radians(110.0), "rad", "lower mechanical stop of every arm: 110 deg below horizontal, "
                                                     "20 deg past hanging straight down, before the elbows meet "
                                                     "under the base"),
    ("k_stop", 163, 2.0e4, "N.m/rad", "stiffness of a stop (polyurethane bumper, 2.5e6 N/m at 0.09 m "
                                 "from the motor axis); 127 N.m compresses it by 6.4 mrad"),
    ("d_stop", 164, 15.0, "N.m.s/rad", "damping of a stop (coefficient of restitution about 0.4 against "
                                "an arm with the plate's inertia)"),
    ("beta_stop", 166, math.radians(15.0), "rad", "elbow stops: the passive elbow joints keep each leg's "
                                                   "transmission angle (between the forearm and the plane normal "
                                                   "to the elbow's path; 0 = stretched or folded leg) above 15 deg"),
    ("k_stop_elbow", 167, 2.0e4, "N.m/rad", "stiffness of an elbow stop, per rad of transmission angle"),
    ("d_stop_elbow", 168, 15.0, "N.m.s/rad", "damping of an elbow stop"),
    ("dq_stop_ramp", 165, 1.0e-4, "rad", "penetration over which the stop's damping rises from 0 to d_stop (9 um "
                                         "of bumper at 0.09 m), so that the contact torque is continuous"),
]
for name, vr, val, unit, desc in _stops:
    _v(real(name, vr, "parameter", "tunable", initial="exact", start=val, unit=unit, description=desc))
_v(real("h_internal", 140, "parameter", "fixed", initial="exact", start=1e-4, unit="s",
        description="internal RK4 step; a communication step is full steps of it plus, when it is not a "
                    "multiple, one partial step of the rest"))
_v(real("Mtot", 150, "calculatedParameter", "tunable", initial="calculated", unit="kg",
        description="M_plate + 2 M_forearm (without payload; the dynamics add m_payload)"))
_v(real("Itot", 151, "calculatedParameter", "tunable", initial="calculated", unit="kg.m2",
        description="I_act + I_arm"))
