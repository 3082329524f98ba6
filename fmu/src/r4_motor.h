/* r4_motor.h: the motors' torque-speed envelope (docs/interpretation.md, The robot), shared by plants.
 *
 * Interpretation of the paper: when the torque drives the motor faster (tau * w > 0) the
 * available torque is tau_peak up to |w| = w_corner, falls linearly to 0 at w_max and is 0
 * above; otherwise (braking, or w = 0) only |tau| <= tau_peak. It is evaluated at the present
 * speed inside every RK4 stage, so it does not depend on the step size.
 */
#ifndef R4_MOTOR_H
#define R4_MOTOR_H

#include <math.h>

/* requires 0 < w_corner < w_max (checked with the parameters); *clipped set to 1 when clipped */
static inline double r4_envelope(double tau, double w, double tau_peak, double w_corner, double w_max,
                                 int *clipped)
{
    double avail = tau_peak;
    if (tau * w > 0.0) {
        const double aw = fabs(w);
        if (aw >= w_max)
            avail = 0.0;
        else if (aw > w_corner)
            avail = tau_peak * (w_max - aw) / (w_max - w_corner);
    }
    if (tau > avail) {
        *clipped = 1;
        return avail;
    }
    if (tau < -avail) {
        *clipped = 1;
        return -avail;
    }
    *clipped = 0;
    return tau;
}

#endif /* R4_MOTOR_H */
