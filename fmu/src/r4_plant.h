/* r4_plant.h: what the R4 plant models (models/R4Simplified, models/R4HighFidelity) share beyond the
 * kinematics and the motor envelope: the contract variables they both have under the same names
 * (tau[1..4], m_payload, q, w, x, v, a, tau_applied, n_clipped, x_start, the geometry, mass and
 * motor parameters), and the code around them.
 *
 * - input checks of tau and m_payload, the common parameter checks and calculated parameters
 * - the (x, v) part of the states: start at rest at x_start, get, set
 * - the cache of the kinematics at the last output state (ModelData.kin, kin_x, kin_valid)
 * - the error messages of a failed kinematics evaluation
 * - the symmetric 3x3 solve of the plate's equation of motion, M Xdd = b
 * - writing the contract outputs q, w, tau_applied, n_clipped, x, v, a, der(x), der(v)
 * - the mechanical stops (stops_on) of the arms and of the elbows, and their outputs tau_stop,
 *   P_stop, n_at_stop
 *
 * The states of both plants start with X = x[0..2], V = x[3..5]. ModelData (config.h) must have,
 * besides r[] and i[], the fields kin (the kinematics of the model's own type), double kin_x[6],
 * int kin_valid and double stop_trig[8]. Each model file keeps only its own physics and its own
 * extra variables.
 *
 * Bits of the flags that model_rhs OR-s: 1 << i motor i clipped, 16 << i leg i at a stop (of its arm
 * or of its elbow).
 */
#ifndef R4_PLANT_H
#define R4_PLANT_H

#include <math.h>
#include <stddef.h>

#include "fmu_glue.h"
#include "r4_kinematics.h"

/* the torque inputs tau[1..4] */
static const ValueReference R4_VR_TAU[4] = {VR_tau_1, VR_tau_2, VR_tau_3, VR_tau_4};

/* a parameter that must be finite and > 0 (strict) or >= 0 */
typedef struct {
    ValueReference vr;
    int strict; /* 1: > 0, 0: >= 0 */
} R4ParamMin;

/* tau[1..4] finite, m_payload finite and >= 0; else log the variable and value, fmi2Error */
fmi2Status r4_plant_check_inputs(const ModelInstance *c);

/* The common parameter checks, in this order: the common geometry / mass / motor / h_internal /
 * stop parameters finite and > 0 or >= 0, then the model's extra ones (extra[0 .. n_extra-1]),
 * then the model's switches and stops_on (Integer, 0 or 1), the stops' range, then
 * w_corner < w_max and I_act + I_arm > 0. Logs the first bad one and returns fmi2Error. */
fmi2Status r4_plant_check_parameters(const ModelInstance *c, const R4ParamMin *extra, size_t n_extra,
                                     const ValueReference *switches, size_t n_switches);

/* after the checks: invalidate the kinematics cache (the geometry may have changed), Mtot, Itot,
 * the stops' cached cos and sin */
void r4_plant_update_parameters(ModelInstance *c);

/* the (x, v) part of the states: x[0..2] = X, x[3..5] = V */
void r4_plant_start_states(const ModelInstance *c, double x[6]); /* X = x_start, V = 0 */
void r4_plant_get_states(const ModelInstance *c, double x[6]);
void r4_plant_set_states(ModelInstance *c, const double x[6]);

/* the kinematics in c->s.d.kin hold for (X, V) exactly (kept by r4_plant_kin_store) */
static inline int r4_plant_kin_hit(const ModelInstance *c, const double X[3], const double V[3])
{
    const double *kx = c->s.d.kin_x;
    return c->s.d.kin_valid && X[0] == kx[0] && X[1] == kx[1] && X[2] == kx[2] && V[0] == kx[3] &&
           V[1] == kx[4] && V[2] == kx[5];
}

/* the model has just stored the kinematics of (X, V) in c->s.d.kin: mark them valid for (X, V) */
void r4_plant_kin_store(ModelInstance *c, const double X[3], const double V[3]);

/* log why the kinematics failed at X (st: R4_KIN_UNREACHABLE, naming the legs that cannot reach
 * X, or R4_KIN_SINGULAR at the 1-based leg bad_leg) and return -1. g: one geometry for all legs
 * (n_geometry 1) or one per leg (n_geometry 4). */
int r4_plant_kin_error(const ModelInstance *c, const R4Geometry *g, int n_geometry, const double X[3], int st,
                       int bad_leg);

/* Xdd = M^-1 b for the symmetric positive definite M (upper triangle used, not modified; not
 * const: ISO C has no implicit conversion to a pointer to const arrays) by the adjugate, into A;
 * logs and returns -1 if A is not finite (at state X, V), else 0 */
static inline int r4_plant_solve(const ModelInstance *c, double M[3][3], const double b[3],
                                 const double X[3], const double V[3], double A[3])
{
    const double c00 = M[1][1] * M[2][2] - M[1][2] * M[1][2];
    const double c01 = M[0][2] * M[1][2] - M[0][1] * M[2][2];
    const double c02 = M[0][1] * M[1][2] - M[0][2] * M[1][1];
    const double c11 = M[0][0] * M[2][2] - M[0][2] * M[0][2];
    const double c12 = M[0][1] * M[0][2] - M[0][0] * M[1][2];
    const double c22 = M[0][0] * M[1][1] - M[0][1] * M[0][1];
    const double det = 1.0 / (M[0][0] * c00 + M[0][1] * c01 + M[0][2] * c02); /* its inverse */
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

/* ---- mechanical stops (stops_on) ----
 * Each arm's range is [q_stop_min, q_stop_max] (its true angle q, downward from horizontal). Beyond
 * it the stop, a stiff spring-damper contact, pushes the arm back with
 *     f = k_stop p + d_stop min(1, p / dq_stop_ramp) dp/dt >= 0
 * (p > 0 the penetration, rad): tau_stop = -f at the lower stop (q > q_stop_max), +f at the upper
 * one (q < q_stop_min). The damping rises over the first dq_stop_ramp of penetration, so the
 * torque is continuous in the state (a variable-step solver without event indicators sees no
 * jump), and f is clipped at 0: a separating stop never pulls the arm. The stop torque acts on
 * the arm like the motor's (generalized force J_i tau_stop_i on the plate); it does work, and
 * P_stop = -sum tau_stop_i w_i is what the power balance needs. Inside the range (sign tests on
 * cos q, sin q against cached cos, sin of the limits: no trigonometric function) it is 0. */
static inline double r4_stop_torque(const ModelInstance *c, int i, double cq, double sq, double w, unsigned *flags)
{
    const double *cs = c->s.d.stop_trig; /* cos, sin of q_stop_min, then of q_stop_max */
    const double two_pi = 6.283185307179586476925;
    double p, f, ramp;
    int lower;
    if (!c->s.d.i[VR_stops_on])
        return 0.0;
    if (sq * cs[2] - cq * cs[3] > 0.0) /* sin(q - q_stop_max) > 0 */
        lower = 1;
    else if (cs[1] * cq - cs[0] * sq > 0.0) /* sin(q_stop_min - q) > 0 */
        lower = 0;
    else
        return 0.0;
    p = lower ? atan2(sq, cq) - c->s.d.r[VR_q_stop_max] : c->s.d.r[VR_q_stop_min] - atan2(sq, cq);
    if (p < -0.5 * two_pi) /* the angle wrapped at +-pi */
        p += two_pi;
    if (!(p > 0.0)) /* at the limit up to rounding */
        return 0.0;
    ramp = p < c->s.d.r[VR_dq_stop_ramp] ? p / c->s.d.r[VR_dq_stop_ramp] : 1.0;
    f = c->s.d.r[VR_k_stop] * p + c->s.d.r[VR_d_stop] * ramp * (lower ? w : -w);
    if (!(f > 0.0))
        return 0.0;
    *flags |= 16u << i;
    return lower ? -f : f;
}

/* The elbow stops (stops_on): the passive elbow joints' limits keep each leg's transmission angle
 * beta = asin(mu) (r4_leg_transmission: 90 deg at the best, 0 where the leg stretches or folds
 * and the model breaks down) at or above beta_stop. Below it the stop pushes beta back with
 *     f = k_stop_elbow p + d_stop_elbow min(1, p / dq_stop_ramp) dp/dt >= 0,  p = beta_stop - beta,
 * a generalized force f dbeta/dX on the plate (the gradient of the stop's potential along the
 * constraint), never pulling. It adds that force to F and -F.V (the power it takes) to *P_stop.
 * The test mu >= sin(beta_stop) costs one dot product: mu = 1 / (l |J|) with J the leg's row of
 * Jm (|d| = L).
 * A leg evaluated by the kinematics' continuation (ext: its transmission below mu_ext =
 * sin(beta_stop / 2), r4_kinematics.h; no state a torque drives the plant to, only a
 * variable-step solver's trial states beyond the stretched legs) continues beta linearly in the
 * leg's reach margin S2 = (mu L)^2 from that edge, with the slope dbeta/dS2 = 1 / (2 L^2 mu_ext
 * cos beta_ext) it has there: p and dbeta/dX are continuous across the edge and the penalty keeps
 * growing (S2 falls without bound beyond the stretched leg), so the trial state gets a strong
 * restoring force instead of an error. */
static inline void r4_elbow_stop(const ModelInstance *c, const R4Geometry *g, int i, const double X[3],
                                 const double V[3], double cq, double sq, const double J[3], int ext, double F[3],
                                 double *P_stop, unsigned *flags)
{
    const double s_min = c->s.d.stop_trig[4] * g->l; /* sin(beta_stop) l */
    double mu, grad[3], cb, beta, p, pdot, ramp, f, gb[3];
    int k;
    if (!c->s.d.i[VR_stops_on])
        return;
    if (ext) {
        const double mu_e = c->s.d.stop_trig[5], slope = 1.0 / (2.0 * g->L * g->L * mu_e * c->s.d.stop_trig[6]);
        const double S2 = r4_leg_reach(g, i, X, grad);
        p = c->s.d.r[VR_beta_stop] - c->s.d.stop_trig[7] + (mu_e * mu_e * g->L * g->L - S2) * slope;
        for (k = 0; k < 3; k++)
            gb[k] = grad[k] * slope; /* dbeta/dX */
    } else {
        if ((J[0] * J[0] + J[1] * J[1] + J[2] * J[2]) * s_min * s_min <= 1.0)
            return;
        if (r4_leg_transmission(g, i, X, cq, sq, &mu, grad) || !(mu < 1.0))
            return;
        beta = asin(mu);
        cb = sqrt(1.0 - mu * mu);
        p = c->s.d.r[VR_beta_stop] - beta;
        if (!(p > 0.0)) /* at the limit up to rounding */
            return;
        for (k = 0; k < 3; k++)
            gb[k] = grad[k] / cb; /* dbeta/dX */
    }
    pdot = -(gb[0] * V[0] + gb[1] * V[1] + gb[2] * V[2]);
    ramp = p < c->s.d.r[VR_dq_stop_ramp] ? p / c->s.d.r[VR_dq_stop_ramp] : 1.0;
    f = c->s.d.r[VR_k_stop_elbow] * p + c->s.d.r[VR_d_stop_elbow] * ramp * pdot;
    if (!(f > 0.0))
        return;
    for (k = 0; k < 3; k++)
        F[k] += f * gb[k];
    *P_stop += f * pdot;
    *flags |= 16u << i;
}

/* Both stops of leg i at the kinematics k: returns the arm stop's torque (r4_stop_torque) and takes
 * its power tau_stop w from *P_stop; adds the elbow stop's plate force to F and its power to *P_stop
 * (r4_elbow_stop). What each plant's dynamics calls per leg. */
static inline double r4_leg_stops(const ModelInstance *c, const R4Geometry *g, int i, const double X[3],
                                  const double V[3], const R4Kinematics *k, double F[3], double *P_stop,
                                  unsigned *flags)
{
    const double tau = r4_stop_torque(c, i, k->c[i], k->s[i], k->w[i], flags);
    *P_stop -= tau * k->w[i];
    r4_elbow_stop(c, g, i, X, V, k->c[i], k->s[i], k->Jm[i], (k->ext >> i) & 1u, F, P_stop, flags);
    return tau;
}

/* mu_ext of the kinematics (r4_kinematics.h): sin(beta_stop / 2) with the stops on (continued
 * trial states meet the elbow stops' growing penalty), 0 with them off (the plant then fails where
 * a leg cannot reach, as it always did) */
static inline double r4_plant_mu_ext(const ModelInstance *c)
{
    return c->s.d.i[VR_stops_on] ? c->s.d.stop_trig[5] : 0.0;
}

/* at the start state (fmi2ExitInitializationMode): every leg reaches x_start without the
 * continuation (else logs and returns 1) and, with the stops on, no arm and no elbow starts beyond
 * its stop (else logs, naming the parameter, and returns -1). g: n_geometry 1 or 4 as in
 * r4_plant_kin_error. */
int r4_plant_check_start(const ModelInstance *c, const R4Geometry *g, int n_geometry);

/* the contract outputs: q[1..4] = q, w[1..4] = k->w, tau_applied = tau_app, n_clipped and n_at_stop
 * = the number of motors / arms flagged in flags, x = der(x) = X, v = V, a = der(v) = A; and the
 * stops' tau_stop[1..4], P_stop */
void r4_plant_write_outputs(ModelInstance *c, const double X[3], const double V[3], const double A[3],
                            const double q[4], const R4Kinematics *k, const double tau_app[4],
                            const double tau_stop[4], double P_stop, unsigned flags);

#endif /* R4_PLANT_H */
