within R4;
model SimplifiedPlant "Simplified R4 dynamics (paper eq. 1) with the motor torque-speed envelope; interface of the R4Simplified FMU"
  // ---- interface (the plant contract of the README) ----
  input R4.Torque tau[4] "Commanded motor torques";
  input R4.Mass m_payload "Payload carried by the plate";
  output R4.Angle q[4] "Arm angles (encoders), downward from horizontal";
  output R4.AngularVelocity w[4] "Arm speeds";
  output R4.Length x[3](start = x_start, each fixed = true) "Plate position";
  output R4.Velocity v[3](each start = 0, each fixed = true) "Plate velocity";
  output R4.Acceleration a[3] "Plate acceleration (kinematic; gravity not included)";
  output R4.Torque tau_applied[4] "Torque after the torque-speed envelope";
  output R4.Torque tau_stop[4] "Torque of each arm's mechanical stops on the arm (0 inside [q_stop_min, q_stop_max])";

  // ---- parameters (the `identified` set, docs/interpretation.md) ----
  parameter R4.Length x_start[3] = {0, 0, -0.55} "Initial plate position (plate at rest)";
  parameter R4.Length rb = 0.135 "Base radius";
  parameter R4.Length rtp = 0.05 "Traveling-plate radius";
  parameter R4.Length l_arm = 0.2 "Arm length";
  parameter R4.Length L_forearm = 0.53 "Forearm length";
  parameter R4.Mass M_plate = 0.495 "Effective plate mass (identified: Mtot 0.625 kg without payload)";
  parameter R4.Mass M_forearm = 0.065 "Forearm mass (half of each of the 4 forearms at the plate)";
  parameter R4.MomentOfInertia I_act = 0.003 "Actuator (rotor) inertia";
  parameter R4.MomentOfInertia I_arm = 0.009 "Arm inertia (identified: Itot 0.012 kg.m2)";
  parameter R4.Torque tau_peak = 127 "Motor peak torque";
  parameter R4.AngularVelocity w_corner = 28.797932657906436 "Corner speed of the envelope (275 rpm)";
  parameter R4.AngularVelocity w_max = 57.59586531581287 "Maximum motor speed (550 rpm)";
  parameter Integer stops_on = 1 "Mechanical stops of the arms (0 off, 1 on)";
  parameter R4.Angle q_stop_min = -0.3490658503988659 "Upper stop of every arm: 20 deg above horizontal";
  parameter R4.Angle q_stop_max = 1.9198621771937625 "Lower stop of every arm: 110 deg below horizontal";
  parameter Real k_stop(unit = "N.m/rad") = 20000.0 "Stiffness of an arm stop";
  parameter Real d_stop(unit = "N.m.s/rad") = 15.0 "Damping of an arm stop";
  parameter R4.Angle dq_stop_ramp = 0.0001 "Penetration over which a stop's damping rises from 0 to its value";
  parameter R4.Angle beta_stop = 0.2617993877991494 "Elbow stops: smallest transmission angle of a leg (15 deg)";
  parameter Real k_stop_elbow(unit = "N.m/rad") = 20000.0 "Stiffness of an elbow stop";
  parameter Real d_stop_elbow(unit = "N.m.s/rad") = 15.0 "Damping of an elbow stop";

  R4.Mass Mtot "Lumped moving mass: M_plate + 4 M_forearm / 2 + m_payload";
  R4.MomentOfInertia Itot "Lumped arm inertia I_act + I_arm";
  Real Jm[4, 3](each unit = "rad/m") "Inverse Jacobian, w = Jm v";
  Real jdv[4](each unit = "rad/s2") "Jm_dot * v";
  Real F_elbow[4, 3](each unit = "N") "Plate force of each leg's elbow stop";
equation
  Mtot = M_plate + 2*M_forearm + m_payload;
  Itot = I_act + I_arm;
  q = R4.inverseKinematics(x, rb, rtp, l_arm, L_forearm);
  Jm = R4.inverseJacobian(x, q, rb, rtp, l_arm);
  jdv = R4.jacobianDotTimesVelocity(x, v, q, rb, rtp, l_arm);
  w = Jm*v;
  for i in 1:4 loop
    tau_applied[i] = R4.torqueEnvelope(tau[i], w[i], tau_peak, w_corner, w_max);
    tau_stop[i] = stops_on*R4.stopTorque(q[i], w[i], q_stop_min, q_stop_max, k_stop, d_stop, dq_stop_ramp);
    F_elbow[i, :] = stops_on*R4.elbowStopForce(x, v, q[i], R4.legDirection(i), rb, rtp, l_arm, L_forearm,
                                               beta_stop, k_stop_elbow, d_stop_elbow, dq_stop_ramp);
  end for;
  der(x) = v;
  der(v) = a;
  // Eq. 1 with the stops: (Mtot I3 + Itot Jm^T Jm) a = Jm^T (tau_applied + tau_stop - Itot Jm_dot v) + sum F_elbow
  (Mtot*identity(3) + Itot*transpose(Jm)*Jm)*a = transpose(Jm)*(tau_applied + tau_stop - Itot*jdv)
    + F_elbow[1, :] + F_elbow[2, :] + F_elbow[3, :] + F_elbow[4, :];
  annotation(
    experiment(StartTime = 0, StopTime = 0.2, Interval = 1e-4, Tolerance = 1e-10),
    Documentation(info = "<html>
<p>Hypotheses of eq. 1: no joint friction, forearm inertia neglected (mass split half/half),
gravity neglected. States: x, v. The arm angles q are the closed-form inverse kinematics of x,
so the model has no kinematic constraint to solve.</p>
<p>The envelope is evaluated on the present arm speed inside the dynamics (a function: no events).
Here tau_applied is the instantaneous applied torque; the C FMU reports the mean over its step.</p>
<p>Beyond eq. 1: each arm's mechanical stops (stopTorque), zero between q_stop_min and q_stop_max,
and each elbow's (elbowStopForce), zero above the transmission angle beta_stop, so the plant stays
valid under any torque (the same contacts as the C FMU).</p>
</html>"));
end SimplifiedPlant;
