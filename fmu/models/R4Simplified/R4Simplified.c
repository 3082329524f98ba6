/* R4Simplified.c: the physics of the R4 simplified plant, nothing else (the FMI side is in
 * src/fmi2_glue.c).
 *
 * States: plate position X and velocity V. Dynamics (the paper's eq. 1):
 *     Xdd = (Mtot I3 + Itot Jm^T Jm)^-1 Jm^T (tau_applied - Itot Jm_dot Xdot)
 *     Mtot = M_plate + 2 M_forearm + m_payload (half of each of the 4 forearms at the plate),
 *     Itot = I_act + I_arm.
 * Hypotheses: no joint friction, forearm inertia neglected, gravity neglected.
 * tau_applied is the commanded torque clipped by the torque-speed envelope at the present
 * motor speed w = Jm V (r4_motor.h), evaluated in every RK4 stage.
 * Beyond eq. 1, the mechanical stops (r4_plant.h, stops_on): outside [q_stop_min, q_stop_max] an
 * arm's stop torque tau_stop joins tau_applied, and below the transmission angle beta_stop an
 * elbow's stop force F_e acts on the plate; both are zero inside, so eq. 1 is unchanged over the
 * workspace: M Xdd = Jm^T (tau_applied + tau_stop - Itot Jm_dot Xdot) + sum F_e.
 * The kinematics of the last output state are kept (ModelData.kin) and reused when a stage is
 * evaluated at exactly that state (the first RK4 stage of the next step); a parameter change
 * invalidates them.
 */
#include "fmu_glue.h"
#include "r4_kinematics.h"
#include "r4_motor.h"
#include "r4_plant.h"

#define R(vr) (c->s.d.r[(vr)])

/* eq. 1 at (X, V) with the held torques; fills the kinematics k, the acceleration A, aux (the applied
 * torques [0..3], the stop torques [4..7], the stops' power [8]) and the clipped / at-stop bits */
static int plate_acceleration(const ModelInstance *c, const double X[3], const double V[3], R4Kinematics *k,
                              double A[3], double aux[NAUX], unsigned *flags)
{
    const R4Geometry g = {R(VR_rb), R(VR_rtp), R(VR_l_arm), R(VR_L_forearm)};
    const double Mtot = R(VR_M_plate) + 2.0 * R(VR_M_forearm) + R(VR_m_payload);
    const double Itot = R(VR_I_act) + R(VR_I_arm);
    double M[3][3], b[3];
    int leg = 0, i, j, st;

    if (r4_plant_kin_hit(c, X, V)) {
        *k = c->s.d.kin;
        st = R4_KIN_OK;
    } else
        st = r4_kinematics(&g, X, V, r4_plant_mu_ext(c), k, &leg);
    if (st != R4_KIN_OK)
        return r4_plant_kin_error(c, &g, 1, X, st, leg);
    double Fe[3] = {0.0, 0.0, 0.0};
    aux[8] = 0.0;
    for (i = 0; i < 4; i++) {
        int cl;
        aux[i] = r4_envelope(R(R4_VR_TAU[i]), k->w[i], R(VR_tau_peak), R(VR_w_corner), R(VR_w_max), &cl);
        if (cl)
            *flags |= 1u << i;
        aux[4 + i] = r4_leg_stops(c, &g, i, X, V, k, Fe, aux + 8, flags);
    }
    /* M = Mtot I + Itot Jm^T Jm, b = Jm^T (tau_applied + tau_stop - Itot Jm_dot Xdot) */
    for (i = 0; i < 3; i++) {
        b[i] = 0.0;
        for (j = 0; j < 3; j++)
            M[i][j] = 0.0;
    }
    for (i = 0; i < 4; i++) {
        const double *J = k->Jm[i];
        const double f = aux[i] - Itot * k->jdv[i] + aux[4 + i];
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
    b[0] += Fe[0];
    b[1] += Fe[1];
    b[2] += Fe[2];
    M[0][0] = Mtot + Itot * M[0][0];
    M[1][1] = Mtot + Itot * M[1][1];
    M[2][2] = Mtot + Itot * M[2][2];
    M[0][1] *= Itot;
    M[0][2] *= Itot;
    M[1][2] *= Itot;
    return r4_plant_solve(c, M, b, X, V, A);
}

static void write_outputs(ModelInstance *c, const double X[3], const double V[3], const R4Kinematics *k,
                          const double A[3], const double aux[NAUX], unsigned flags)
{
    double q[4];
    int i;
    c->s.d.kin = *k;
    r4_plant_kin_store(c, X, V);
    for (i = 0; i < 4; i++)
        q[i] = r4_angle(k->c[i], k->s[i]);
    r4_plant_write_outputs(c, X, V, A, q, k, aux, aux + 4, aux[8], flags);
}

/* ------------------------------------------------------------------ model API for the glue */

fmi2Status model_validate_parameters(ModelInstance *c)
{
    if (r4_plant_check_parameters(c, NULL, 0, NULL, 0) != fmi2OK)
        return fmi2Error;
    r4_plant_update_parameters(c);
    return fmi2OK;
}

int model_check_start(ModelInstance *c)
{
    const R4Geometry g = {R(VR_rb), R(VR_rtp), R(VR_l_arm), R(VR_L_forearm)};
    return r4_plant_check_start(c, &g, 1);
}

fmi2Status model_check_inputs(ModelInstance *c)
{
    return r4_plant_check_inputs(c);
}

void model_start_states(const ModelInstance *c, double x[NX])
{
    r4_plant_start_states(c, x);
}

void model_get_states(const ModelInstance *c, double x[NX])
{
    r4_plant_get_states(c, x);
}

void model_set_states(ModelInstance *c, const double x[NX])
{
    r4_plant_set_states(c, x);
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
    double A[3], aux_end[NAUX];
    unsigned flags_end = 0; /* clipping or contact at the end state belongs to the next step */
    if (plate_acceleration(c, x, x + 3, &k, A, aux_end, &flags_end))
        return -1;
    write_outputs(c, x, x + 3, &k, A, aux_mean, flags);
    return 0;
}

int model_eval(ModelInstance *c)
{
    R4Kinematics k;
    double x[NX], A[3], aux[NAUX];
    unsigned flags = 0;
    model_get_states(c, x);
    if (plate_acceleration(c, x, x + 3, &k, A, aux, &flags))
        return -1;
    write_outputs(c, x, x + 3, &k, A, aux, flags);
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
