within R4;
model HighFidelityPlant "Higher-fidelity R4 dynamics: gravity, rod forearms, joint friction, built geometry, drive lag with back-EMF, encoder quantization; interface of the R4HighFidelity FMU"
  // ---- interface (the plant contract of the README) ----
  input R4.Torque tau[4] "Commanded motor torques";
  input R4.Mass m_payload "Payload carried by the plate";
  output R4.Angle q[4] "Arm angles as the encoders read them: true angle + dq0, quantized";
  output R4.AngularVelocity w[4] "Arm speeds";
  output R4.Length x[3](start = x_start, each fixed = true) "Plate position";
  output R4.Velocity v[3](each start = 0, each fixed = true) "Plate velocity";
  output R4.Acceleration a[3] "Plate acceleration (kinematic)";
  output R4.Torque tau_applied[4] "Torque the motors apply (after drive / envelope, before friction)";
  output R4.Angle q_true[4] "True arm angles";
  output R4.Torque tau_stop[4] "Torque of each arm's mechanical stops on the arm (0 inside [q_stop_min, q_stop_max])";

  // ---- parameters: those of SimplifiedPlant (identified set) ----
  parameter R4.Length x_start[3] = {0, 0, -0.55} "Initial plate position (plate at rest)";
  parameter R4.Length rb = 0.135 "Base radius (nominal)";
  parameter R4.Length rtp = 0.05 "Traveling-plate radius";
  parameter R4.Length l_arm = 0.2 "Arm length (nominal)";
  parameter R4.Length L_forearm = 0.53 "Forearm length (nominal)";
  parameter R4.Mass M_plate = 0.495 "Plate mass (identified; rod_forearms = 0 adds 2 M_forearm)";
  parameter R4.Mass M_forearm = 0.065 "Mass of one forearm";
  parameter R4.MomentOfInertia I_act = 0.003 "Actuator (rotor) inertia";
  parameter R4.MomentOfInertia I_arm = 0.009 "Arm inertia (identified)";
  parameter R4.Torque tau_peak = 127 "Motor peak torque (drive: peak current times Kt)";
  parameter R4.AngularVelocity w_corner = 28.797932657906436 "Corner speed (275 rpm), drive_on = 0 only";
  parameter R4.AngularVelocity w_max = 57.59586531581287 "Maximum speed (550 rpm), drive_on = 0 only";

  // ---- switches (0 off, 1 on) and effect parameters, as in the C FMU ----
  parameter Integer gravity_on = 1 "Gravity on plate, payload, forearms, arms";
  parameter Integer rod_forearms = 1 "Forearms as uniform rods";
  parameter Integer friction_on = 1 "Viscous + smoothed Coulomb joint friction";
  parameter Integer geometry_errors_on = 1 "Built geometry and encoder offsets";
  parameter Integer drive_on = 1 "Current-loop lag and back-EMF";
  parameter Integer quantization_on = 1 "Encoder quantization";
  parameter R4.Acceleration g = 9.81 "Gravitational acceleration (-z)";
  parameter R4.Mass M_arm = 0.26 "Mass of one arm";
  parameter R4.Length r_arm_com = 0.123 "Motor axis to arm centre of mass";
  parameter Real b_visc(unit = "N.m.s/rad") = 0.009486832980505138 "Viscous friction per motor (median of the prior)";
  parameter R4.Torque tau_c = 0.31622776601683794 "Coulomb friction per motor (median of the prior)";
  parameter R4.AngularVelocity w_eps = 0.01 "Speed scale of tanh(w / w_eps)";
  parameter R4.Length drb = 0.05e-3 "Base radius offset (median size of the prior's band)";
  parameter Real tau_drive(unit = "s") = 9.188814923696534e-05 "Current-loop time constant (median of the prior)";
  parameter Real Kt(unit = "N.m/A") = 9.722920159795787 "Torque constant = back-EMF constant";
  parameter Real R_winding(unit = "Ohm") = 21.436359407423783 "Winding resistance";
  parameter Real U_bus(unit = "V") = 560 "Bus voltage";
  parameter Real counts_per_rev = 1048576 "Encoder counts per revolution";
  parameter R4.Length dl_arm[4] = {0.15e-3, -0.15e-3, 0.15e-3, -0.15e-3} "Arm length offsets (median size)";
  parameter R4.Length dL_forearm[4] = {-0.15e-3, 0.15e-3, 0.15e-3, -0.15e-3} "Forearm length offsets (median size)";
  parameter R4.Angle dq0[4] = {0.25e-3, -0.25e-3, 0.25e-3, -0.25e-3} "Encoder zero offsets (median size)";
  parameter Integer stops_on = 1 "Mechanical stops of the arms (0 off, 1 on)";
  parameter R4.Angle q_stop_min = -0.3490658503988659 "Upper stop of every arm: 20 deg above horizontal";
  parameter R4.Angle q_stop_max = 1.9198621771937625 "Lower stop of every arm: 110 deg below horizontal";
  parameter Real k_stop(unit = "N.m/rad") = 20000.0 "Stiffness of an arm stop";
  parameter Real d_stop(unit = "N.m.s/rad") = 15.0 "Damping of an arm stop";
  parameter R4.Angle dq_stop_ramp = 0.0001 "Penetration over which a stop's damping rises from 0 to its value";
  parameter R4.Angle beta_stop = 0.2617993877991494 "Elbow stops: smallest transmission angle of a leg (15 deg)";
  parameter Real k_stop_elbow(unit = "N.m/rad") = 20000.0 "Stiffness of an elbow stop";
  parameter Real d_stop_elbow(unit = "N.m.s/rad") = 15.0 "Damping of an elbow stop";

  R4.Torque tau_m[4](each start = 0, each fixed = true) "Drive torque states";
protected
  constant Real U[4, 3] = {{1, 0, 0}, {0, 1, 0}, {-1, 0, 0}, {0, -1, 0}} "Leg directions u_i";
  constant Real ez[3] = {0, 0, 1};
  parameter Real geo = geometry_errors_on;
  parameter R4.Length rbi = rb + geo*drb "Built base radius";
  parameter R4.Length li[4] = {l_arm + geo*dl_arm[i] for i in 1:4} "Built arm lengths";
  parameter R4.Length Li[4] = {L_forearm + geo*dL_forearm[i] for i in 1:4} "Built forearm lengths";
  parameter Real rod = rod_forearms;
  parameter Real grav = gravity_on;
  parameter Real fric = friction_on;
  parameter Real qstep(unit = "rad") = 2*R4.pi/counts_per_rev;
  parameter R4.MomentOfInertia Itot = I_act + I_arm;
  Real P[4, 3];
  Real E[4];
  Real F[4];
  Real G[4];
  Real d[4, 3] "B_i - A_i";
  Real r[4, 3] "dA_i/dq_i";
  Real s[4, 3] "d2A_i/dq_i2";
  Real l2J[4, 3] "l_i^2 J_i";
  Real Jm[4, 3](each unit = "rad/m") "Inverse Jacobian of the built geometry";
  Real dd[4, 3];
  Real jdv[4](each unit = "rad/s2") "Jm_dot * v";
  R4.Torque hi[4] "Upper torque limit of the drive at speed w";
  R4.Torque lo[4] "Lower torque limit of the drive at speed w";
  R4.Torque tau_f[4] "Joint friction torque";
  R4.Torque Q[4] "Net joint torque";
  R4.Mass Mp "Mass at the plate in the kinetic energy";
  Real M[3, 3](each unit = "kg") "Mass matrix in plate coordinates";
  Real cvec[3](each unit = "N") "Velocity terms";
  Real qm[4] "Encoder angle before quantization";
  Real F_elbow[4, 3](each unit = "N") "Plate force of each leg's elbow stop";
equation
  for i in 1:4 loop
    P[i, :] = x + (rtp - rbi)*U[i, :];
    E[i] = P[i, :]*U[i, :];
    F[i] = -P[i, 3];
    G[i] = (P[i, :]*P[i, :] + li[i]^2 - Li[i]^2)/(2*li[i]);
    q_true[i] = atan2(F[i], E[i]) - acos(G[i]/sqrt(E[i]^2 + F[i]^2));
    d[i, :] = P[i, :] - li[i]*(cos(q_true[i])*U[i, :] - sin(q_true[i])*ez);
    r[i, :] = li[i]*(-sin(q_true[i])*U[i, :] - cos(q_true[i])*ez);
    s[i, :] = li[i]*(-cos(q_true[i])*U[i, :] + sin(q_true[i])*ez);
    Jm[i, :] = d[i, :]/(d[i, :]*r[i, :]);
    l2J[i, :] = li[i]^2*Jm[i, :];
    w[i] = Jm[i, :]*v;
    dd[i, :] = v - r[i, :]*w[i];
    jdv[i] = (dd[i, :]*dd[i, :] - (d[i, :]*s[i, :])*w[i]^2)/(d[i, :]*r[i, :]);
    // drive: current limit tau_peak, voltage limit Kt (+-U_bus - Kt w) / R_winding
    hi[i] = min(tau_peak, Kt*(U_bus - Kt*w[i])/R_winding);
    lo[i] = max(-tau_peak, Kt*(-U_bus - Kt*w[i])/R_winding);
    der(tau_m[i]) = if drive_on == 1 then (min(hi[i], max(lo[i], tau[i])) - tau_m[i])/tau_drive else 0;
    tau_applied[i] = if drive_on == 1 then min(hi[i], max(lo[i], tau_m[i]))
                     else R4.torqueEnvelope(tau[i], w[i], tau_peak, w_corner, w_max);
    tau_f[i] = fric*(b_visc*w[i] + tau_c*tanh(w[i]/w_eps));
    tau_stop[i] = stops_on*R4.stopTorque(q_true[i], w[i], q_stop_min, q_stop_max, k_stop, d_stop, dq_stop_ramp);
    F_elbow[i, :] = stops_on*R4.elbowStopForce(x, v, q_true[i], U[i, :], rbi, rtp, li[i], Li[i],
                                               beta_stop, k_stop_elbow, d_stop_elbow, dq_stop_ramp);
    Q[i] = tau_applied[i] - tau_f[i] + tau_stop[i] + grav*g*(M_arm*r_arm_com + 0.5*M_forearm*li[i])*cos(q_true[i]);
    qm[i] = q_true[i] + geo*dq0[i];
    q[i] = if quantization_on == 1 then qstep*floor(qm[i]/qstep + 0.5) else qm[i];
  end for;
  Mp = M_plate + m_payload + (1 - rod)*2*M_forearm;
  M = Mp*identity(3) + Itot*transpose(Jm)*Jm
      + rod*(M_forearm/3)*(transpose(Jm)*l2J + (transpose(Jm)*r + transpose(r)*Jm)/2 + 4*identity(3));
  cvec = Itot*transpose(Jm)*jdv
         + rod*((M_forearm/6)*(transpose(r)*jdv + transpose(s)*{w[i]^2 for i in 1:4})
                + (M_forearm/3)*transpose(l2J)*jdv);
  der(x) = v;
  der(v) = a;
  M*a = transpose(Jm)*Q - cvec - {0, 0, grav*(M_plate + m_payload + 2*M_forearm)*g}
      + F_elbow[1, :] + F_elbow[2, :] + F_elbow[3, :] + F_elbow[4, :];
  annotation(
    experiment(StartTime = 0, StopTime = 0.2, Interval = 1e-4, Tolerance = 1e-10),
    Documentation(info = "<html>
<p>The equations of fmu/models/R4HighFidelity/R4HighFidelity.c (derivation in its README.md):
M(X) a + c(X, v) = Jm^T Q + F_g with the rod forearms' mass matrix
M = Mp I + Itot Jm^T Jm + m/3 sum (l_i^2 J_i J_i^T + (J_i r_i^T + r_i J_i^T)/2 + I),
c = Itot Jm^T jdv + m/6 sum (r_i jdv_i + s_i w_i^2) + m/3 sum l_i^2 J_i jdv_i.
With every effect switch 0 it is SimplifiedPlant (both have the arms' mechanical stops, stops_on).</p>
<p>Differences to the C FMU: the drive's guard for speeds above twice the no-load speed (where the
current and voltage limits cross) is left out; tau_applied is instantaneous (the FMU reports the
step's mean).</p>
</html>"));
end HighFidelityPlant;
