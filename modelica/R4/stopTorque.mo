within R4;
function stopTorque "Torque of an arm's mechanical stops at angle q and speed w: a stiff spring-damper contact that never pulls"
  input Real q(unit = "rad") "Arm angle (true), downward from horizontal";
  input Real w(unit = "rad/s") "Arm speed";
  input Real q_min(unit = "rad") "Upper stop (arm raised)";
  input Real q_max(unit = "rad") "Lower stop (arm lowered)";
  input Real k(unit = "N.m/rad") "Stiffness of a stop";
  input Real d(unit = "N.m.s/rad") "Damping of a stop";
  input Real ramp(unit = "rad") "Penetration over which the damping rises from 0 to d";
  output Real tau(unit = "N.m") "Torque of the stop on the arm";
protected
  Real p(unit = "rad") "Penetration";
algorithm
  // As the C FMU (fmu/src/r4_plant.h): f = k p + d min(1, p / ramp) dp/dt, clipped at 0 (a
  // separating stop does not pull). A function: its branches generate no events.
  if q > q_max then
    p := q - q_max;
    tau := -max(0, k*p + d*min(1, p/ramp)*w);
  elseif q < q_min then
    p := q_min - q;
    tau := max(0, k*p - d*min(1, p/ramp)*w);
  else
    tau := 0;
  end if;
end stopTorque;
