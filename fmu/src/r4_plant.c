/* r4_plant.c: the code the R4 plant models share around their common contract variables
 * (r4_plant.h). Compiled with the model's config.h, like the glue. */
#include <stdio.h>

#include "r4_plant.h"

#define R(vr) (c->s.d.r[(vr)])
#define I(vr) (c->s.d.i[(vr)])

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
static const ValueReference VR_TAU_STOP[4] = {VR_tau_stop_1, VR_tau_stop_2, VR_tau_stop_3, VR_tau_stop_4};

/* the parameters both plants have */
static const R4ParamMin COMMON_PARAMS[] = {
    {VR_rb, 1}, {VR_rtp, 0}, {VR_l_arm, 1}, {VR_L_forearm, 1}, {VR_M_plate, 1}, {VR_M_forearm, 0},
    {VR_I_act, 0}, {VR_I_arm, 0}, {VR_tau_peak, 0}, {VR_w_corner, 1}, {VR_w_max, 1}, {VR_h_internal, 1},
    {VR_k_stop, 1}, {VR_d_stop, 0}, {VR_dq_stop_ramp, 1}, {VR_k_stop_elbow, 1}, {VR_d_stop_elbow, 0},
};
#define PI_ 3.14159265358979323846

fmi2Status r4_plant_check_inputs(const ModelInstance *c)
{
    int i;
    for (i = 0; i < 4; i++)
        if (!isfinite(R(R4_VR_TAU[i]))) {
            fmu_log_error(c, "input tau[%d] = %g N.m is not a finite number", i + 1, R(R4_VR_TAU[i]));
            return fmi2Error;
        }
    if (!isfinite(R(VR_m_payload)) || R(VR_m_payload) < 0.0) {
        fmu_log_error(c, "input m_payload = %g kg is invalid: it must be finite and >= 0", R(VR_m_payload));
        return fmi2Error;
    }
    return fmi2OK;
}

static fmi2Status check_min(const ModelInstance *c, const R4ParamMin *p, size_t n)
{
    size_t k;
    for (k = 0; k < n; k++) {
        const double v = R(p[k].vr);
        if (!isfinite(v) || (p[k].strict ? !(v > 0.0) : !(v >= 0.0))) {
            fmu_log_error(c, "parameter %s = %g is invalid: it must be finite and %s", fmu_var_name(p[k].vr), v,
                          p[k].strict ? "> 0" : ">= 0");
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* RK4's amplification factor |R(z)|, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, at z = h lambda */
static double rk4_gain(double zr, double zi)
{
    /* Horner in complex arithmetic */
    double pr = 1.0 / 24.0, pi_ = 0.0, t;
    static const double coef[4] = {1.0 / 6.0, 0.5, 1.0, 1.0};
    int k;
    for (k = 0; k < 4; k++) {
        t = pr * zr - pi_ * zi + coef[k];
        pi_ = pr * zi + pi_ * zr;
        pr = t;
    }
    return sqrt(pr * pr + pi_ * pi_);
}

/* RK4 at step h is stable on the contact I s^2 + rho d s + k = 0 (the stop's spring-damper on an
 * inertia I) for every damper ramp rho in [0, 1]: both roots' h lambda inside RK4's region */
static int rk4_stable_contact(double k, double d, double I_, double h)
{
    int j;
    for (j = 0; j <= 20; j++) {
        const double b = 0.05 * j * d / I_, w2 = k / I_, disc = 0.25 * b * b - w2; /* s = -b/2 +- sqrt(disc) */
        if (disc < 0.0) {
            if (rk4_gain(-0.5 * b * h, sqrt(-disc) * h) > 1.0 + 1e-12) /* 1e-12: |R| rounds above 1 at tiny h */
                return 0;
        } else if (rk4_gain((-0.5 * b - sqrt(disc)) * h, 0.0) > 1.0 + 1e-12 ||
                   rk4_gain((-0.5 * b + sqrt(disc)) * h, 0.0) > 1.0 + 1e-12)
            return 0;
    }
    return 1;
}

/* The stops' contact must be stable under the RK4 of h_internal (else the first impact blows up, and
 * the step fails later far from its cause). The contact's fastest mode, an inertia I on the spring
 * k and the damper d: the arm stops on I = Itot, a lower bound of the inertia an arm stop meets
 * however many arms touch (M >= Itot Jm^T Jm); the elbow stops on Itot / c^2 with
 * c = (L + l) / (L cos beta_stop), because dbeta/dX = (r + J (s . d - l^2)) / (l L cos beta) is
 * mostly c J, the direction in which the arm's inertia resists (c = 1.43 at the defaults; the
 * stiffest pose measured, four elbow stops at once under the centred plate, has 1.36).
 * elbow: 0 arm stops (k_stop, d_stop), 1 elbow stops (k_stop_elbow, d_stop_elbow). */
static fmi2Status check_stop_stiffness(const ModelInstance *c, int elbow)
{
    const double Itot = R(VR_I_act) + R(VR_I_arm), h = R(VR_h_internal);
    const double cf = elbow ? (R(VR_L_forearm) + R(VR_l_arm)) / (R(VR_L_forearm) * cos(R(VR_beta_stop))) : 1.0;
    const double I_ = Itot / (cf * cf), k = R(elbow ? VR_k_stop_elbow : VR_k_stop), d = R(elbow ? VR_d_stop_elbow : VR_d_stop);
    double lo, hi;
    int n;
    if (rk4_stable_contact(k, d, I_, h))
        return fmi2OK;
    /* the largest stable stiffness at this h, and the longest stable h at this stiffness */
    for (lo = 0.0, hi = k, n = 0; n < 60; n++)
        if (rk4_stable_contact(0.5 * (lo + hi), d, I_, h)) lo = 0.5 * (lo + hi); else hi = 0.5 * (lo + hi);
    {
        const double k_max = lo;
        const char *kn = elbow ? "k_stop_elbow" : "k_stop", *dn = elbow ? "d_stop_elbow" : "d_stop";
        char advice[160];
        for (lo = 0.0, hi = h, n = 0; n < 60; n++)
            if (rk4_stable_contact(k, d, I_, 0.5 * (lo + hi))) lo = 0.5 * (lo + hi); else hi = 0.5 * (lo + hi);
        if (k_max > 1e-6 * k)
            snprintf(advice, sizeof advice, "%s <= %.3g or h_internal <= %.3g s", kn, 0.99 * k_max, 0.99 * lo);
        else /* the damper alone (rate d / I) is too fast for this h, whatever the spring */
            snprintf(advice, sizeof advice, "h_internal <= %.3g s (the damper alone, %s / I = %.3g 1/s, needs it)",
                     0.99 * lo, dn, d / I_);
        fmu_log_error(c, "parameters %s = %g N.m/rad, %s = %g N.m.s/rad and h_internal = %g s: the %s stops' contact "
                         "(frequency sqrt(%s / I) = %.3g rad/s, I = %.3g kg m2) is unstable under RK4 at h_internal "
                         "(h sqrt(k / I) = %.3g; RK4 needs at most 2.83 undamped): the first impact would blow up; "
                         "choose %s (or stops_on = 0)",
                      kn, k, dn, d, h, elbow ? "elbow" : "arm", kn, sqrt(k / I_), I_, h * sqrt(k / I_), advice);
    }
    return fmi2Error;
}

fmi2Status r4_plant_check_parameters(const ModelInstance *c, const R4ParamMin *extra, size_t n_extra,
                                     const ValueReference *switches, size_t n_switches)
{
    size_t k;
    if (check_min(c, COMMON_PARAMS, sizeof COMMON_PARAMS / sizeof COMMON_PARAMS[0]) != fmi2OK ||
        check_min(c, extra, n_extra) != fmi2OK)
        return fmi2Error;
    for (k = 0; k <= n_switches; k++) {
        const ValueReference sw = k < n_switches ? switches[k] : VR_stops_on;
        if (I(sw) != 0 && I(sw) != 1) {
            fmu_log_error(c, "parameter %s = %d is invalid: a switch is 0 (off) or 1 (on)", fmu_var_name(sw), I(sw));
            return fmi2Error;
        }
    }
    /* the stops' sign tests need a range shorter than a half turn; beyond -90 deg or 135 deg an arm
     * is folded against the base or under it */
    if (!(R(VR_q_stop_min) >= -0.5 * PI_ && R(VR_q_stop_min) < R(VR_q_stop_max) && R(VR_q_stop_max) <= 0.75 * PI_ &&
          R(VR_q_stop_max) - R(VR_q_stop_min) < PI_)) {
        fmu_log_error(c, "parameters q_stop_min = %g rad and q_stop_max = %g rad: need -pi/2 <= q_stop_min < "
                         "q_stop_max <= 3 pi/4 and a range below pi", R(VR_q_stop_min), R(VR_q_stop_max));
        return fmi2Error;
    }
    if (!(R(VR_beta_stop) > 0.0 && R(VR_beta_stop) < 0.25 * PI_)) {
        fmu_log_error(c, "parameter beta_stop = %g rad is invalid: the elbow stop's transmission angle must be "
                         "between 0 and pi/4", R(VR_beta_stop));
        return fmi2Error;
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
    if (I(VR_stops_on) && (check_stop_stiffness(c, 0) != fmi2OK || check_stop_stiffness(c, 1) != fmi2OK))
        return fmi2Error;
    return fmi2OK;
}

void r4_plant_update_parameters(ModelInstance *c)
{
    c->s.d.kin_valid = 0; /* the geometry may have changed */
    R(VR_Mtot) = R(VR_M_plate) + 2.0 * R(VR_M_forearm);
    R(VR_Itot) = R(VR_I_act) + R(VR_I_arm);
    c->s.d.stop_trig[0] = cos(R(VR_q_stop_min));
    c->s.d.stop_trig[1] = sin(R(VR_q_stop_min));
    c->s.d.stop_trig[2] = cos(R(VR_q_stop_max));
    c->s.d.stop_trig[3] = sin(R(VR_q_stop_max));
    c->s.d.stop_trig[4] = sin(R(VR_beta_stop));
    c->s.d.stop_trig[7] = 0.5 * R(VR_beta_stop);
    c->s.d.stop_trig[5] = sin(c->s.d.stop_trig[7]);
    c->s.d.stop_trig[6] = cos(c->s.d.stop_trig[7]);
}

void r4_plant_start_states(const ModelInstance *c, double x[6])
{
    int i;
    for (i = 0; i < 3; i++) {
        x[i] = R(VR_X_START[i]);
        x[3 + i] = 0.0;
    }
}

void r4_plant_get_states(const ModelInstance *c, double x[6])
{
    int i;
    for (i = 0; i < 3; i++) {
        x[i] = R(VR_X[i]);
        x[3 + i] = R(VR_V[i]);
    }
}

void r4_plant_set_states(ModelInstance *c, const double x[6])
{
    int i;
    for (i = 0; i < 3; i++) {
        R(VR_X[i]) = x[i];
        R(VR_V[i]) = x[3 + i];
    }
}

void r4_plant_kin_store(ModelInstance *c, const double X[3], const double V[3])
{
    int i;
    for (i = 0; i < 3; i++) {
        c->s.d.kin_x[i] = X[i];
        c->s.d.kin_x[3 + i] = V[i];
    }
    c->s.d.kin_valid = 1;
}

int r4_plant_kin_error(const ModelInstance *c, const R4Geometry *g, int n_geometry, const double X[3], int st,
                       int bad_leg)
{
    if (st == R4_KIN_UNREACHABLE) {
        char legs[32] = "";
        int n = 0, i;
        for (i = 0; i < 4; i++) {
            double cq, sq;
            if (r4_leg_ik(&g[n_geometry > 1 ? i : 0], i, X, &cq, &sq) != R4_KIN_OK) {
                legs[2 * n] = (char)('1' + i);
                legs[2 * n + 1] = ' ';
                n++;
            }
        }
        if (n > 0)
            legs[2 * n - 1] = '\0';
        if (I(VR_stops_on) && isfinite(X[0]) && isfinite(X[1]) && isfinite(X[2]))
            /* with the stops every state near the workspace is evaluable (r4_kinematics.h): this one
             * lies beyond what the stops hold back */
            fmu_log_error(c, "plate position x = (%.6g, %.6g, %.6g) m: %s %s cannot reach it, far outside the "
                             "robot: the state diverged (torques far beyond what the stops hold, or an explicit "
                             "integration with steps too long for the stops' contact, sqrt(k_stop / Itot) = %.3g "
                             "rad/s)", X[0], X[1], X[2], n > 1 ? "legs" : "leg", legs,
                          sqrt(R(VR_k_stop) / R(VR_Itot)));
        else
            fmu_log_error(c, "plate position x = (%.6g, %.6g, %.6g) m: %s %s cannot reach it (outside the reachable "
                             "workspace, or not finite)", X[0], X[1], X[2], n > 1 ? "legs" : "leg", legs);
        return -1;
    }
    fmu_log_error(c, "plate position x = (%.6g, %.6g, %.6g) m: leg %d is singular there (forearm tangent to the "
                     "arm's circle)", X[0], X[1], X[2], bad_leg);
    return -1;
}

int r4_plant_check_start(const ModelInstance *c, const R4Geometry *g, int n_geometry)
{
    const double X[3] = {R(VR_X_START[0]), R(VR_X_START[1]), R(VR_X_START[2])}, V0[3] = {0.0, 0.0, 0.0};
    R4Kinematics k;
    int i, leg = 0, st;
    if (n_geometry > 1) {
        R4KinematicsLegs kl;
        st = r4_kinematics_legs(g, X, V0, 0.0, &kl, &leg);
        k = kl.k;
    } else
        st = r4_kinematics(g, X, V0, 0.0, &k, &leg);
    if (st != R4_KIN_OK) {
        r4_plant_kin_error(c, g, n_geometry, X, st, leg);
        return 1;
    }
    if (!I(VR_stops_on))
        return 0;
    for (i = 0; i < 4; i++) {
        const R4Geometry *gi = &g[n_geometry > 1 ? i : 0];
        double F[3] = {0.0, 0.0, 0.0}, P = 0.0, tau;
        unsigned flags = 0;
        tau = r4_stop_torque(c, i, k.c[i], k.s[i], 0.0, &flags);
        if (flags) {
            const int upper = tau > 0.0;
            fmu_log_error(c, "parameter %s = %g rad: arm %d starts beyond its stop, at q = %g rad (x_start = (%g, %g, %g) "
                             "m; the arms' range is [q_stop_min, q_stop_max] = [%g, %g] rad): choose a range that "
                             "contains the start state, or another x_start", upper ? "q_stop_min" : "q_stop_max",
                          R(upper ? VR_q_stop_min : VR_q_stop_max), i + 1, r4_angle(k.c[i], k.s[i]), X[0], X[1], X[2],
                          R(VR_q_stop_min), R(VR_q_stop_max));
            return -1;
        }
        r4_elbow_stop(c, gi, i, X, V0, k.c[i], k.s[i], k.Jm[i], 0, F, &P, &flags);
        if (flags) {
            double mu, grad[3];
            r4_leg_transmission(gi, i, X, k.c[i], k.s[i], &mu, grad);
            fmu_log_error(c, "parameter beta_stop = %g rad: leg %d starts beyond its elbow stop, at a transmission "
                             "angle of %g rad (x_start = (%g, %g, %g) m): choose a smaller beta_stop, or an x_start "
                             "where every leg's transmission angle is at least beta_stop", R(VR_beta_stop), i + 1,
                          asin(mu < 1.0 ? mu : 1.0), X[0], X[1], X[2]);
            return -1;
        }
    }
    return 0;
}

void r4_plant_write_outputs(ModelInstance *c, const double X[3], const double V[3], const double A[3],
                            const double q[4], const R4Kinematics *k, const double tau_app[4],
                            const double tau_stop[4], double P_stop, unsigned flags)
{
    int i, n = 0, n_stop = 0;
    for (i = 0; i < 4; i++) {
        R(VR_Q[i]) = q[i];
        R(VR_W[i]) = k->w[i];
        R(VR_TAU_APPLIED[i]) = tau_app[i];
        R(VR_TAU_STOP[i]) = tau_stop[i];
        n += (flags >> i) & 1u;
        n_stop += (flags >> (4 + i)) & 1u;
    }
    R(VR_P_stop) = P_stop;
    c->s.d.i[VR_n_at_stop] = n_stop;
    for (i = 0; i < 3; i++) {
        R(VR_X[i]) = X[i];
        R(VR_V[i]) = V[i];
        R(VR_A[i]) = A[i];
        R(VR_DER_X[i]) = V[i];
        R(VR_DER_V[i]) = A[i];
    }
    c->s.d.i[VR_n_clipped] = n;
}
