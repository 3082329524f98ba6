/* R4HighFidelity.c: the physics of the R4 higher-fidelity plant, nothing else (the FMI side is in
 * src/fmi2_glue.c). Derivations and default values: README.md of this folder.
 *
 * States: plate position X, velocity V, drive torques tau_m[4] (NX = 10).
 * Generalized coordinates X (the plate only translates); the arm angles follow from the
 * closed-form inverse kinematics of the BUILT geometry (per leg g_i: rb + drb, rtp,
 * l_arm + dl_arm[i], L_forearm + dL_forearm[i] when geometry_errors_on).
 *
 * Kinetic energy, with w_i = J_i . V (J_i: row i of Jm), elbow velocity vA_i = r_i w_i:
 *   T = 1/2 Mp |V|^2 + 1/2 Itot sum w_i^2 + sum T_rod,i
 *   rod_forearms = 1: Mp = M_plate + m_payload,
 *       T_rod,i = m/6 (|vA_i|^2 + vA_i.V + |V|^2) = 1/2 m |vG_i|^2 + 1/2 (m/12) |V - vA_i|^2
 *       (uniform rod of mass m = M_forearm: its centre vG = (vA + V)/2, its rotation |V - vA| / L)
 *   rod_forearms = 0: Mp = M_plate + 2 M_forearm + m_payload, T_rod = 0 (eq. 1: half of each
 *       forearm at the plate, the elbow's half dropped).
 * Lagrange's equations (equivalently d'Alembert with the accelerations of the rod centre and of
 * B - A: aA_i = r_i (J_i.Xdd + jdv_i) + s_i w_i^2, r_i . s_i = 0, |r_i| = l_i) give
 *   M(X) Xdd + c(X, V) = sum_i J_i Q_i + F_g
 *   M = Mp I + sum_i [ Itot J_i J_i^T + m/3 ( l_i^2 J_i J_i^T + (J_i r_i^T + r_i J_i^T)/2 + I ) ]
 *   c = sum_i [ Itot J_i jdv_i + m/6 (r_i jdv_i + s_i w_i^2) + m/3 l_i^2 J_i jdv_i ]
 * (the m terms only with rod_forearms), joint torques
 *   Q_i = tau_applied_i - tau_f_i + tau_stop_i + g (M_arm r_arm_com + m l_i / 2) cos q_i
 * (tau_stop_i: the arm's mechanical stops, r4_plant.h, zero inside [q_stop_min, q_stop_max]; the
 * elbows' stops add a plate force below the transmission angle beta_stop)
 * and plate force F_g = -(M_plate + m_payload + 2 m) g e_z (gravity terms only with gravity_on;
 * the forearm's weight acts at its centre, half on the plate, half on the elbow).
 * Friction: tau_f_i = b_visc w_i + tau_c tanh(w_i / w_eps) (friction_on).
 * Drive (drive_on): available torque [lo, hi] = [max(-tau_peak, Kt (-U_bus - Kt w) / R),
 *   min(tau_peak, Kt (U_bus - Kt w) / R)]; tau_m' = (clamp(tau, lo, hi) - tau_m) / tau_drive;
 *   tau_applied = clamp(tau_m, lo, hi). drive_on = 0: tau_applied = r4_envelope(tau), tau_m' = 0.
 * Encoder: q = true angle + dq0 (geometry_errors_on), rounded to a multiple of
 *   2 pi / counts_per_rev (quantization_on). a = Xdd (kinematic).
 * With every switch 0 the equations are those of R4Simplified.
 */
#include <math.h>

#include "fmu_glue.h"
#include "r4_kinematics.h"
#include "r4_motor.h"
#include "r4_plant.h"

#define R(vr) (c->s.d.r[(vr)])
#define I(vr) (c->s.d.i[(vr)])

static const ValueReference VR_QT[4] = {VR_q_true_1, VR_q_true_2, VR_q_true_3, VR_q_true_4};
static const ValueReference VR_TAU_M[4] = {VR_tau_m_1, VR_tau_m_2, VR_tau_m_3, VR_tau_m_4};
static const ValueReference VR_DER_TAU_M[4] = {VR_der_tau_m_1, VR_der_tau_m_2, VR_der_tau_m_3, VR_der_tau_m_4};
static const ValueReference VR_DL_ARM[4] = {VR_dl_arm_1, VR_dl_arm_2, VR_dl_arm_3, VR_dl_arm_4};
static const ValueReference VR_DL_FORE[4] = {VR_dL_forearm_1, VR_dL_forearm_2, VR_dL_forearm_3, VR_dL_forearm_4};
static const ValueReference VR_DQ0[4] = {VR_dq0_1, VR_dq0_2, VR_dq0_3, VR_dq0_4};

/* what one evaluation of the model at a state gives */
typedef struct {
    double A[3];        /* plate acceleration */
    double tau_app[4];  /* applied motor torques */
    double dtau_m[4];   /* drive-state derivatives */
    double P_motor;     /* sum tau_app w */
    double P_fric;      /* sum tau_f w */
    double tau_stop[4]; /* torques of the mechanical stops on the arms */
    double P_stop;      /* -sum tau_stop w */
} Eval;

static void built_geometry(const ModelInstance *c, R4Geometry g[4])
{
    const int geo = I(VR_geometry_errors_on);
    int i;
    for (i = 0; i < 4; i++) {
        g[i].rb = R(VR_rb) + (geo ? R(VR_drb) : 0.0);
        g[i].rtp = R(VR_rtp);
        g[i].l = R(VR_l_arm) + (geo ? R(VR_DL_ARM[i]) : 0.0);
        g[i].L = R(VR_L_forearm) + (geo ? R(VR_DL_FORE[i]) : 0.0);
    }
}

static double clamp(double v, double lo, double hi, int *clipped)
{
    if (v > hi) {
        *clipped = 1;
        return hi;
    }
    if (v < lo) {
        *clipped = 1;
        return lo;
    }
    return v;
}

/* the model at state x with the held inputs: kinematics k, the Eval e, clipped-motor and at-stop bits */
static int evaluate(const ModelInstance *c, const double x[NX], R4KinematicsLegs *k, Eval *e, unsigned *flags)
{
    R4Geometry g[4];
    const double *X = x, *V = x + 3, *tau_m = x + 6;
    const double mf = R(VR_M_forearm), pay = R(VR_m_payload);
    const int rod = I(VR_rod_forearms), grav = I(VR_gravity_on), fric = I(VR_friction_on), drive = I(VR_drive_on);
    const double Itot = R(VR_I_act) + R(VR_I_arm);
    const double Mp = R(VR_M_plate) + pay + (rod ? 0.0 : 2.0 * mf);
    const double gacc = grav ? R(VR_g) : 0.0;
    double M[3][3], b[3], Fe[3] = {0.0, 0.0, 0.0};
    int leg = 0, i, j, st;

    built_geometry(c, g);
    if (r4_plant_kin_hit(c, X, V)) {
        *k = c->s.d.kin;
        st = R4_KIN_OK;
    } else
        st = r4_kinematics_legs(g, X, V, r4_plant_mu_ext(c), k, &leg);
    if (st != R4_KIN_OK)
        return r4_plant_kin_error(c, g, 4, X, st, leg);

    for (i = 0; i < 3; i++) {
        b[i] = 0.0;
        for (j = 0; j < 3; j++)
            M[i][j] = 0.0;
    }
    e->P_motor = 0.0;
    e->P_fric = 0.0;
    e->P_stop = 0.0;
    for (i = 0; i < 4; i++) {
        const double *J = k->k.Jm[i], w = k->k.w[i], jdv = k->k.jdv[i];
        double ta, tf = 0.0, f;
        int cl = 0;
        /* motor torque */
        if (drive) {
            const double Kt = R(VR_Kt), U = R(VR_U_bus), Rw = R(VR_R_winding), tp = R(VR_tau_peak);
            double hi = Kt * (U - Kt * w) / Rw, lo = Kt * (-U - Kt * w) / Rw;
            if (hi > tp)
                hi = tp;
            if (lo < -tp)
                lo = -tp;
            if (hi < lo) /* beyond twice the no-load speed: only the voltage limit's midpoint is left */
                hi = lo = 0.5 * (hi + lo);
            e->dtau_m[i] = (clamp(R(R4_VR_TAU[i]), lo, hi, &cl) - tau_m[i]) / R(VR_tau_drive);
            ta = clamp(tau_m[i], lo, hi, &cl);
        } else {
            ta = r4_envelope(R(R4_VR_TAU[i]), w, R(VR_tau_peak), R(VR_w_corner), R(VR_w_max), &cl);
            e->dtau_m[i] = 0.0;
        }
        if (cl)
            *flags |= 1u << i;
        e->tau_app[i] = ta;
        if (fric) {
            tf = R(VR_b_visc) * w + R(VR_tau_c) * tanh(w / R(VR_w_eps));
            e->P_fric += tf * w;
        }
        e->P_motor += ta * w;
        e->tau_stop[i] = r4_leg_stops(c, &g[i], i, X, V, &k->k, Fe, &e->P_stop, flags);
        /* generalized force Q_i and velocity term Itot jdv_i: f = Q_i - Itot jdv_i */
        f = ta - tf - Itot * jdv + e->tau_stop[i];
        if (grav)
            f += gacc * (R(VR_M_arm) * R(VR_r_arm_com) + 0.5 * mf * g[i].l) * k->k.c[i];
        if (rod)
            f -= mf / 3.0 * g[i].l * g[i].l * jdv;
        b[0] += J[0] * f;
        b[1] += J[1] * f;
        b[2] += J[2] * f;
        M[0][0] += J[0] * J[0] * Itot;
        M[0][1] += J[0] * J[1] * Itot;
        M[0][2] += J[0] * J[2] * Itot;
        M[1][1] += J[1] * J[1] * Itot;
        M[1][2] += J[1] * J[2] * Itot;
        M[2][2] += J[2] * J[2] * Itot;
        if (rod) {
            const double *r = k->r[i], *s = k->s[i], m3 = mf / 3.0, ll = g[i].l * g[i].l, m6 = mf / 6.0;
            for (j = 0; j < 3; j++)
                b[j] -= m6 * (r[j] * jdv + s[j] * w * w);
            M[0][0] += m3 * (ll * J[0] * J[0] + J[0] * r[0] + 1.0);
            M[0][1] += m3 * (ll * J[0] * J[1] + 0.5 * (J[0] * r[1] + r[0] * J[1]));
            M[0][2] += m3 * (ll * J[0] * J[2] + 0.5 * (J[0] * r[2] + r[0] * J[2]));
            M[1][1] += m3 * (ll * J[1] * J[1] + J[1] * r[1] + 1.0);
            M[1][2] += m3 * (ll * J[1] * J[2] + 0.5 * (J[1] * r[2] + r[1] * J[2]));
            M[2][2] += m3 * (ll * J[2] * J[2] + J[2] * r[2] + 1.0);
        }
    }
    if (grav)
        b[2] -= (R(VR_M_plate) + pay + 2.0 * mf) * gacc;
    b[0] += Fe[0];
    b[1] += Fe[1];
    b[2] += Fe[2];
    M[0][0] += Mp;
    M[1][1] += Mp;
    M[2][2] += Mp;
    return r4_plant_solve(c, M, b, X, V, e->A);
}

/* kinetic and potential energy at state x with kinematics k (diagnostic outputs) */
static void energies(const ModelInstance *c, const double x[NX], const R4KinematicsLegs *k, double *Ek, double *Ep)
{
    R4Geometry g[4];
    const double *V = x + 3;
    const double mf = R(VR_M_forearm), pay = R(VR_m_payload);
    const int rod = I(VR_rod_forearms);
    const double Itot = R(VR_I_act) + R(VR_I_arm);
    const double Mp = R(VR_M_plate) + pay + (rod ? 0.0 : 2.0 * mf);
    const double V2 = V[0] * V[0] + V[1] * V[1] + V[2] * V[2];
    double T = 0.5 * Mp * V2, P = 0.0;
    int i;
    built_geometry(c, g);
    for (i = 0; i < 4; i++) {
        const double w = k->k.w[i];
        T += 0.5 * Itot * w * w;
        if (rod) {
            const double *r = k->r[i];
            const double rv = r[0] * V[0] + r[1] * V[1] + r[2] * V[2];
            T += mf / 6.0 * (g[i].l * g[i].l * w * w + w * rv + V2);
        }
    }
    if (I(VR_gravity_on)) {
        const double z = x[2];
        P = (R(VR_M_plate) + pay) * z;
        for (i = 0; i < 4; i++) {
            const double sq = k->k.s[i];
            P += -R(VR_M_arm) * R(VR_r_arm_com) * sq + 0.5 * mf * (z - g[i].l * sq);
        }
        P *= R(VR_g);
    }
    *Ek = T;
    *Ep = P;
}

/* the outputs at state x; aux: the step's means (co-simulation) or the instantaneous values at x
 * (model exchange), laid out as in model_rhs */
static void write_outputs(ModelInstance *c, const double x[NX], const R4KinematicsLegs *k, const Eval *e,
                          const double aux[NAUX], unsigned flags)
{
    const int geo = I(VR_geometry_errors_on), quant = I(VR_quantization_on);
    const double step = 2.0 * 3.14159265358979323846 / R(VR_counts_per_rev);
    double Ek, Ep;
    double q[4];
    int i;
    c->s.d.kin = *k;
    r4_plant_kin_store(c, x, x + 3);
    for (i = 0; i < 4; i++) {
        const double qt = r4_angle(k->k.c[i], k->k.s[i]);
        double qm = qt + (geo ? R(VR_DQ0[i]) : 0.0);
        if (quant)
            qm = step * floor(qm / step + 0.5);
        R(VR_QT[i]) = qt;
        q[i] = qm;
        R(VR_TAU_M[i]) = x[6 + i];
        R(VR_DER_TAU_M[i]) = e->dtau_m[i];
    }
    r4_plant_write_outputs(c, x, x + 3, e->A, q, &k->k, aux, aux + 6, aux[10], flags);
    energies(c, x, k, &Ek, &Ep);
    R(VR_E_kin) = Ek;
    R(VR_E_pot) = Ep;
    R(VR_P_motor) = aux[4];
    R(VR_P_friction) = aux[5];
}

/* the per-stage quantities the RK4 loop averages: applied torques [0..3], motor power [4], friction
 * power [5], stop torques [6..9], stops' power [10] */
static void eval_aux(const Eval *e, double aux[NAUX])
{
    int i;
    for (i = 0; i < 4; i++) {
        aux[i] = e->tau_app[i];
        aux[6 + i] = e->tau_stop[i];
    }
    aux[4] = e->P_motor;
    aux[5] = e->P_fric;
    aux[10] = e->P_stop;
}

/* ------------------------------------------------------------------ model API for the glue */

fmi2Status model_validate_parameters(ModelInstance *c)
{
    static const R4ParamMin positive[] = {
        {VR_g, 0}, {VR_M_arm, 0}, {VR_r_arm_com, 0}, {VR_b_visc, 0}, {VR_tau_c, 0}, {VR_w_eps, 1},
        {VR_tau_drive, 1}, {VR_Kt, 1}, {VR_R_winding, 1}, {VR_U_bus, 1}, {VR_counts_per_rev, 1},
    };
    static const ValueReference switches[] = {VR_gravity_on, VR_rod_forearms, VR_friction_on, VR_geometry_errors_on,
                                              VR_drive_on, VR_quantization_on};
    int i;
    if (r4_plant_check_parameters(c, positive, sizeof positive / sizeof positive[0], switches,
                                  sizeof switches / sizeof switches[0]) != fmi2OK)
        return fmi2Error;
    if (!(fabs(R(VR_drb)) < 0.1 * R(VR_rb))) {
        fmu_log_error(c, "parameter drb = %g m is invalid: it must be finite and smaller than rb / 10", R(VR_drb));
        return fmi2Error;
    }
    for (i = 0; i < 4; i++) {
        if (!(fabs(R(VR_DL_ARM[i])) < 0.1 * R(VR_l_arm))) {
            fmu_log_error(c, "parameter dl_arm[%d] = %g m is invalid: it must be finite and smaller than l_arm / 10",
                          i + 1, R(VR_DL_ARM[i]));
            return fmi2Error;
        }
        if (!(fabs(R(VR_DL_FORE[i])) < 0.1 * R(VR_L_forearm))) {
            fmu_log_error(c, "parameter dL_forearm[%d] = %g m is invalid: it must be finite and smaller than "
                             "L_forearm / 10", i + 1, R(VR_DL_FORE[i]));
            return fmi2Error;
        }
        if (!(fabs(R(VR_DQ0[i])) < 0.1)) {
            fmu_log_error(c, "parameter dq0[%d] = %g rad is invalid: it must be finite and below 0.1 rad in size",
                          i + 1, R(VR_DQ0[i]));
            return fmi2Error;
        }
    }
    r4_plant_update_parameters(c);
    R(VR_w_noload) = R(VR_U_bus) / R(VR_Kt);
    R(VR_tau_stall_voltage) = R(VR_Kt) * R(VR_U_bus) / R(VR_R_winding);
    R(VR_w_corner_drive) = R(VR_tau_stall_voltage) > R(VR_tau_peak)
                               ? (1.0 - R(VR_tau_peak) / R(VR_tau_stall_voltage)) * R(VR_w_noload)
                               : 0.0;
    return fmi2OK;
}

int model_check_start(ModelInstance *c)
{
    R4Geometry g[4];
    built_geometry(c, g);
    return r4_plant_check_start(c, g, 4);
}

fmi2Status model_check_inputs(ModelInstance *c)
{
    return r4_plant_check_inputs(c);
}

void model_start_states(const ModelInstance *c, double x[NX])
{
    int i;
    r4_plant_start_states(c, x);
    for (i = 0; i < 4; i++)
        x[6 + i] = 0.0;
}

void model_get_states(const ModelInstance *c, double x[NX])
{
    int i;
    r4_plant_get_states(c, x);
    for (i = 0; i < 4; i++)
        x[6 + i] = R(VR_TAU_M[i]);
}

void model_set_states(ModelInstance *c, const double x[NX])
{
    int i;
    r4_plant_set_states(c, x);
    for (i = 0; i < 4; i++)
        R(VR_TAU_M[i]) = x[6 + i];
}

int model_rhs(const ModelInstance *c, const double x[NX], double dx[NX], double aux[NAUX], unsigned *flags)
{
    R4KinematicsLegs k;
    Eval e;
    int i;
    if (evaluate(c, x, &k, &e, flags))
        return -1;
    for (i = 0; i < 3; i++) {
        dx[i] = x[3 + i];
        dx[3 + i] = e.A[i];
    }
    for (i = 0; i < 4; i++)
        dx[6 + i] = e.dtau_m[i];
    eval_aux(&e, aux);
    return 0;
}

int model_step_outputs(ModelInstance *c, const double x[NX], const double aux_mean[NAUX], unsigned flags)
{
    R4KinematicsLegs k;
    Eval e;
    unsigned flags_end = 0; /* clipping or contact at the end state belongs to the next step */
    if (evaluate(c, x, &k, &e, &flags_end))
        return -1;
    write_outputs(c, x, &k, &e, aux_mean, flags);
    return 0;
}

int model_eval(ModelInstance *c)
{
    R4KinematicsLegs k;
    Eval e;
    double x[NX], aux[NAUX];
    unsigned flags = 0;
    model_get_states(c, x);
    if (evaluate(c, x, &k, &e, &flags))
        return -1;
    eval_aux(&e, aux);
    write_outputs(c, x, &k, &e, aux, flags);
    return 0;
}

void model_nominals(const ModelInstance *c, double nominal[NX])
{
    int i;
    for (i = 0; i < 6; i++)
        nominal[i] = 1.0;
    for (i = 6; i < NX; i++)
        nominal[i] = R(VR_tau_peak) > 0.0 ? R(VR_tau_peak) : 1.0;
}

double model_internal_step(const ModelInstance *c)
{
    return R(VR_h_internal);
}
