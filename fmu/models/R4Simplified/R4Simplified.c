/* R4Simplified.c: the physics of the R4 simplified plant, nothing else (the FMI side is in
 * src/fmi2_glue.c).
 *
 * States: plate position X and velocity V. Dynamics (R4_PAPER.md eq. 1):
 *     Xdd = (Mtot I3 + Itot Jm^T Jm)^-1 Jm^T (tau_applied - Itot Jm_dot Xdot)
 *     Mtot = M_plate + 2 M_forearm + m_payload (half of each of the 4 forearms at the plate),
 *     Itot = I_act + I_arm.
 * Hypotheses: no joint friction, forearm inertia neglected, gravity neglected.
 * tau_applied is the commanded torque clipped by the torque-speed envelope at the present
 * motor speed w = Jm V (r4_motor.h), evaluated in every RK4 stage.
 * The kinematics of the last output state are kept (ModelData.kin) and reused when a stage is
 * evaluated at exactly that state (the first RK4 stage of the next step); a parameter change
 * invalidates them.
 */
#include <math.h>

#include "fmu_glue.h"
#include "r4_kinematics.h"
#include "r4_motor.h"

#define R(vr) (c->s.d.r[(vr)])

static const ValueReference VR_TAU[4] = {VR_tau_1, VR_tau_2, VR_tau_3, VR_tau_4};
static const ValueReference VR_Q[4] = {VR_q_1, VR_q_2, VR_q_3, VR_q_4};
static const ValueReference VR_W[4] = {VR_w_1, VR_w_2, VR_w_3, VR_w_4};
static const ValueReference VR_TAU_APPLIED[4] = {VR_tau_applied_1, VR_tau_applied_2, VR_tau_applied_3,
                                                 VR_tau_applied_4};
static const ValueReference VR_X[3] = {VR_x_1, VR_x_2, VR_x_3};
static const ValueReference VR_V[3] = {VR_v_1, VR_v_2, VR_v_3};
static const ValueReference VR_A[3] = {VR_a_1, VR_a_2, VR_a_3};
static const ValueReference VR_DER_X[3] = {VR_der_x_1, VR_der_x_2, VR_der_x_3};
static const ValueReference VR_DER_V[3] = {VR_der_v_1, VR_der_v_2, VR_der_v_3};
static const ValueReference VR_X_START[3] = {VR_x_start_1, VR_x_start_2, VR_x_start_3};

/* eq. 1 at (X, V) with the held torques; fills the kinematics k, the acceleration A, the applied
 * torques and the clipped-motor bits */
static int plate_acceleration(const ModelInstance *c, const double X[3], const double V[3], R4Kinematics *k,
                              double A[3], double tau_app[4], unsigned *clipped)
{
    const R4Geometry g = {R(VR_rb), R(VR_rtp), R(VR_l_arm), R(VR_L_forearm)};
    const double Mtot = R(VR_M_plate) + 2.0 * R(VR_M_forearm) + R(VR_m_payload);
    const double Itot = R(VR_I_act) + R(VR_I_arm);
    double M[3][3], b[3], c00, c01, c02, c11, c12, c22, det; /* det: its inverse */
    int leg = 0, i, j, st;

    if (c->s.d.kin_valid && X[0] == c->s.d.kin_x[0] && X[1] == c->s.d.kin_x[1] && X[2] == c->s.d.kin_x[2] &&
        V[0] == c->s.d.kin_x[3] && V[1] == c->s.d.kin_x[4] && V[2] == c->s.d.kin_x[5]) {
        *k = c->s.d.kin;
        st = R4_KIN_OK;
    } else
        st = r4_kinematics(&g, X, V, k, &leg);
    if (st == R4_KIN_UNREACHABLE) {
        char legs[32] = "";
        int n = 0;
        for (i = 0; i < 4; i++) {
            double cq, sq;
            if (r4_leg_ik(&g, i, X, &cq, &sq) != R4_KIN_OK) {
                legs[2 * n] = (char)('1' + i);
                legs[2 * n + 1] = ' ';
                n++;
            }
        }
        if (n > 0)
            legs[2 * n - 1] = '\0';
        fmu_log_error(c, "plate position x = (%.6g, %.6g, %.6g) m: %s %s cannot reach it (outside the reachable "
                         "workspace, or not finite)", X[0], X[1], X[2], n > 1 ? "legs" : "leg", legs);
        return -1;
    }
    if (st != R4_KIN_OK) {
        fmu_log_error(c, "plate position x = (%.6g, %.6g, %.6g) m: leg %d is singular there (forearm tangent to the "
                         "arm's circle)", X[0], X[1], X[2], leg);
        return -1;
    }
    for (i = 0; i < 4; i++) {
        int cl;
        tau_app[i] = r4_envelope(R(VR_TAU[i]), k->w[i], R(VR_tau_peak), R(VR_w_corner), R(VR_w_max), &cl);
        if (cl)
            *clipped |= 1u << i;
    }
    /* M = Mtot I + Itot Jm^T Jm, b = Jm^T (tau_applied - Itot Jm_dot Xdot) */
    for (i = 0; i < 3; i++) {
        b[i] = 0.0;
        for (j = 0; j < 3; j++)
            M[i][j] = 0.0;
    }
    for (i = 0; i < 4; i++) {
        const double *J = k->Jm[i];
        const double f = tau_app[i] - Itot * k->jdv[i];
        b[0] += J[0] * f;
        b[1] += J[1] * f;
        b[2] += J[2] * f;
        M[0][0] += J[0] * J[0];
        M[0][1] += J[0] * J[1];
        M[0][2] += J[0] * J[2];
        M[1][1] += J[1] * J[1];
        M[1][2] += J[1] * J[2];
        M[2][2] += J[2] * J[2];
    }
    M[0][0] = Mtot + Itot * M[0][0];
    M[1][1] = Mtot + Itot * M[1][1];
    M[2][2] = Mtot + Itot * M[2][2];
    M[0][1] *= Itot;
    M[0][2] *= Itot;
    M[1][2] *= Itot;
    /* symmetric 3x3 solve by the adjugate (M is symmetric positive definite) */
    c00 = M[1][1] * M[2][2] - M[1][2] * M[1][2];
    c01 = M[0][2] * M[1][2] - M[0][1] * M[2][2];
    c02 = M[0][1] * M[1][2] - M[0][2] * M[1][1];
    c11 = M[0][0] * M[2][2] - M[0][2] * M[0][2];
    c12 = M[0][1] * M[0][2] - M[0][0] * M[1][2];
    c22 = M[0][0] * M[1][1] - M[0][1] * M[0][1];
    det = 1.0 / (M[0][0] * c00 + M[0][1] * c01 + M[0][2] * c02);
    A[0] = (c00 * b[0] + c01 * b[1] + c02 * b[2]) * det;
    A[1] = (c01 * b[0] + c11 * b[1] + c12 * b[2]) * det;
    A[2] = (c02 * b[0] + c12 * b[1] + c22 * b[2]) * det;
    if (!(isfinite(A[0]) && isfinite(A[1]) && isfinite(A[2]))) {
        fmu_log_error(c, "plate acceleration is not finite at x = (%.6g, %.6g, %.6g) m, v = (%.6g, %.6g, %.6g) m/s",
                      X[0], X[1], X[2], V[0], V[1], V[2]);
        return -1;
    }
    return 0;
}

static void write_outputs(ModelInstance *c, const double X[3], const double V[3], const R4Kinematics *k,
                          const double A[3], const double tau_app[4], unsigned clipped)
{
    int i, n = 0;
    c->s.d.kin = *k;
    for (i = 0; i < 3; i++) {
        c->s.d.kin_x[i] = X[i];
        c->s.d.kin_x[3 + i] = V[i];
    }
    c->s.d.kin_valid = 1;
    for (i = 0; i < 4; i++) {
        R(VR_Q[i]) = r4_angle(k->c[i], k->s[i]);
        R(VR_W[i]) = k->w[i];
        R(VR_TAU_APPLIED[i]) = tau_app[i];
        n += (clipped >> i) & 1u;
    }
    for (i = 0; i < 3; i++) {
        R(VR_X[i]) = X[i];
        R(VR_V[i]) = V[i];
        R(VR_A[i]) = A[i];
        R(VR_DER_X[i]) = V[i];
        R(VR_DER_V[i]) = A[i];
    }
    c->s.d.i[VR_n_clipped] = n;
}

/* ------------------------------------------------------------------ model API for the glue */

fmi2Status model_validate_parameters(ModelInstance *c)
{
    static const struct {
        ValueReference vr;
        int strict; /* 1: > 0, 0: >= 0 */
    } positive[] = {
        {VR_rb, 1}, {VR_rtp, 0}, {VR_l_arm, 1}, {VR_L_forearm, 1}, {VR_M_plate, 1}, {VR_M_forearm, 0},
        {VR_I_act, 0}, {VR_I_arm, 0}, {VR_tau_peak, 0}, {VR_w_corner, 1}, {VR_w_max, 1}, {VR_h_internal, 1},
    };
    unsigned k;
    for (k = 0; k < sizeof positive / sizeof positive[0]; k++) {
        const double p = R(positive[k].vr);
        if (!isfinite(p) || (positive[k].strict ? !(p > 0.0) : !(p >= 0.0))) {
            fmu_log_error(c, "parameter %s = %g is invalid: it must be finite and %s", fmu_var_name(positive[k].vr), p,
                          positive[k].strict ? "> 0" : ">= 0");
            return fmi2Error;
        }
    }
    if (!(R(VR_w_max) > R(VR_w_corner))) {
        fmu_log_error(c, "parameters w_corner = %g rad/s and w_max = %g rad/s: need w_corner < w_max",
                      R(VR_w_corner), R(VR_w_max));
        return fmi2Error;
    }
    if (!(R(VR_I_act) + R(VR_I_arm) > 0.0)) {
        fmu_log_error(c, "parameters I_act + I_arm = 0: the total arm inertia must be > 0");
        return fmi2Error;
    }
    c->s.d.kin_valid = 0; /* the geometry may have changed */
    R(VR_Mtot) = R(VR_M_plate) + 2.0 * R(VR_M_forearm);
    R(VR_Itot) = R(VR_I_act) + R(VR_I_arm);
    return fmi2OK;
}

fmi2Status model_check_inputs(ModelInstance *c)
{
    int i;
    for (i = 0; i < 4; i++)
        if (!isfinite(R(VR_TAU[i]))) {
            fmu_log_error(c, "input tau[%d] = %g N.m is not a finite number", i + 1, R(VR_TAU[i]));
            return fmi2Error;
        }
    if (!isfinite(R(VR_m_payload)) || R(VR_m_payload) < 0.0) {
        fmu_log_error(c, "input m_payload = %g kg is invalid: it must be finite and >= 0", R(VR_m_payload));
        return fmi2Error;
    }
    return fmi2OK;
}

void model_start_states(const ModelInstance *c, double x[NX])
{
    int i;
    for (i = 0; i < 3; i++) {
        x[i] = R(VR_X_START[i]);
        x[3 + i] = 0.0;
    }
}

void model_get_states(const ModelInstance *c, double x[NX])
{
    int i;
    for (i = 0; i < 3; i++) {
        x[i] = R(VR_X[i]);
        x[3 + i] = R(VR_V[i]);
    }
}

void model_set_states(ModelInstance *c, const double x[NX])
{
    int i;
    for (i = 0; i < 3; i++) {
        R(VR_X[i]) = x[i];
        R(VR_V[i]) = x[3 + i];
    }
}

int model_rhs(const ModelInstance *c, const double x[NX], double dx[NX], double aux[NAUX], unsigned *flags)
{
    R4Kinematics k;
    if (plate_acceleration(c, x, x + 3, &k, dx + 3, aux, flags))
        return -1;
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    return 0;
}

int model_step_outputs(ModelInstance *c, const double x[NX], const double aux_mean[NAUX], unsigned flags)
{
    R4Kinematics k;
    double A[3], tau_end[4];
    unsigned clip_end = 0; /* clipping at the end state belongs to the next step */
    if (plate_acceleration(c, x, x + 3, &k, A, tau_end, &clip_end))
        return -1;
    write_outputs(c, x, x + 3, &k, A, aux_mean, flags);
    return 0;
}

int model_eval(ModelInstance *c)
{
    R4Kinematics k;
    double x[NX], A[3], tau_app[4];
    unsigned clipped = 0;
    model_get_states(c, x);
    if (plate_acceleration(c, x, x + 3, &k, A, tau_app, &clipped))
        return -1;
    write_outputs(c, x, x + 3, &k, A, tau_app, clipped);
    return 0;
}

void model_nominals(const ModelInstance *c, double nominal[NX])
{
    int i;
    (void)c;
    for (i = 0; i < NX; i++)
        nominal[i] = 1.0;
}

double model_internal_step(const ModelInstance *c)
{
    return R(VR_h_internal);
}
