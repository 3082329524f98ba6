/* r4_kinematics.c: see r4_kinematics.h for the equations. */
#include <math.h>

#include "r4_kinematics.h"

/* u_i for alpha_i = i pi/2, exact (cos(pi/2) in floating point is 6e-17, not 0) */
static const double UX[R4_NLEGS] = {1.0, 0.0, -1.0, 0.0};
static const double UY[R4_NLEGS] = {0.0, 1.0, 0.0, -1.0};

int r4_leg_ik(const R4Geometry *g, int i, const double X[3], double *cq, double *sq)
{
    const double ux = UX[i], uy = UY[i], dr = g->rtp - g->rb;
    const double px = X[0] + dr * ux, py = X[1] + dr * uy, pz = X[2];
    const double E = px * ux + py * uy;
    const double F = -pz;
    const double G = (px * px + py * py + pz * pz + g->l * g->l - g->L * g->L) / (2.0 * g->l);
    const double R2 = E * E + F * F;
    const double S2 = R2 - G * G;
    if (!(S2 >= 0.0) || !(R2 > 0.0)) /* also catches NaN */
        return R4_KIN_UNREACHABLE;
    {
        const double S = sqrt(S2), inv = 1.0 / R2;
        *cq = (E * G + F * S) * inv;
        *sq = (F * G - E * S) * inv;
    }
    return R4_KIN_OK;
}

/* leg i at (X, V): q (as cos, sin), its row of Jm, its speed and (Jm_dot V)_i into k; d = B - A,
 * r = dA/dq and s = d2A/dq2 into the caller's arrays */
static int leg_kinematics(const R4Geometry *g, int i, const double X[3], const double V[3], R4Kinematics *k,
                          double d[3], double r[3], double sv[3])
{
    const double ux = UX[i], uy = UY[i];
    double cq, sq, dr_, inv, qd, dd[3];
    if (r4_leg_ik(g, i, X, &cq, &sq) != R4_KIN_OK)
        return R4_KIN_UNREACHABLE;
    /* d = B - A = X + rtp u - (rb + l cos q) u + l sin q e_z */
    {
        const double radial = g->rtp - g->rb - g->l * cq;
        d[0] = X[0] + radial * ux;
        d[1] = X[1] + radial * uy;
        d[2] = X[2] + g->l * sq;
    }
    r[0] = -g->l * sq * ux;
    r[1] = -g->l * sq * uy;
    r[2] = -g->l * cq;
    sv[0] = -g->l * cq * ux;
    sv[1] = -g->l * cq * uy;
    sv[2] = g->l * sq;
    dr_ = d[0] * r[0] + d[1] * r[1] + d[2] * r[2];
    if (!(fabs(dr_) > 1e-9 * g->l * g->L))
        return R4_KIN_SINGULAR;
    inv = 1.0 / dr_;
    k->c[i] = cq;
    k->s[i] = sq;
    k->Jm[i][0] = d[0] * inv;
    k->Jm[i][1] = d[1] * inv;
    k->Jm[i][2] = d[2] * inv;
    qd = (d[0] * V[0] + d[1] * V[1] + d[2] * V[2]) * inv;
    k->w[i] = qd;
    dd[0] = V[0] - r[0] * qd;
    dd[1] = V[1] - r[1] * qd;
    dd[2] = V[2] - r[2] * qd;
    k->jdv[i] = (dd[0] * dd[0] + dd[1] * dd[1] + dd[2] * dd[2]
                 - (d[0] * sv[0] + d[1] * sv[1] + d[2] * sv[2]) * qd * qd) * inv;
    return R4_KIN_OK;
}

int r4_kinematics(const R4Geometry *g, const double X[3], const double V[3], R4Kinematics *k, int *bad_leg)
{
    int i, st;
    double d[3], r[3], sv[3];
    for (i = 0; i < R4_NLEGS; i++) {
        st = leg_kinematics(g, i, X, V, k, d, r, sv);
        if (st != R4_KIN_OK) {
            *bad_leg = i + 1;
            return st;
        }
    }
    return R4_KIN_OK;
}

double r4_angle(double cq, double sq)
{
    return atan2(sq, cq);
}

int r4_leg_transmission(const R4Geometry *g, int i, const double X[3], double cq, double sq, double *mu,
                        double grad_mu[3])
{
    const double ux = UX[i], uy = UY[i], radial = g->rtp - g->rb - g->l * cq;
    const double d[3] = {X[0] + radial * ux, X[1] + radial * uy, X[2] + g->l * sq};
    const double r[3] = {-g->l * sq * ux, -g->l * sq * uy, -g->l * cq};
    const double s[3] = {-g->l * cq * ux, -g->l * cq * uy, g->l * sq};
    const double D = d[0] * r[0] + d[1] * r[1] + d[2] * r[2];
    const double sd = s[0] * d[0] + s[1] * d[1] + s[2] * d[2];
    const double lL = g->l * g->L, sign = D > 0.0 ? 1.0 : -1.0;
    int k;
    if (D == 0.0)
        return 1;
    *mu = sign * D / lL;
    for (k = 0; k < 3; k++) /* sign (r + J (s.d - l^2)) / (l L), J = d / D */
        grad_mu[k] = sign * (r[k] + d[k] / D * (sd - g->l * g->l)) / lL;
    return 0;
}

int r4_kinematics_legs(const R4Geometry g[R4_NLEGS], const double X[3], const double V[3], R4KinematicsLegs *kl,
                       int *bad_leg)
{
    int i, st;
    for (i = 0; i < R4_NLEGS; i++) {
        st = leg_kinematics(&g[i], i, X, V, &kl->k, kl->d[i], kl->r[i], kl->s[i]);
        if (st != R4_KIN_OK) {
            *bad_leg = i + 1;
            return st;
        }
    }
    return R4_KIN_OK;
}
