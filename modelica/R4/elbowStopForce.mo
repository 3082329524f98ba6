within R4;
function elbowStopForce "Plate force of a leg's elbow stop: keeps the leg's transmission angle at or above beta_min"
  input Real x[3](each unit = "m") "Plate position";
  input Real v[3](each unit = "m/s") "Plate velocity";
  input Real q(unit = "rad") "Arm angle (true) of the leg";
  input Real u[3] "Horizontal unit vector of the leg";
  input Real rb(unit = "m") "Base radius (of this leg)";
  input Real rtp(unit = "m") "Traveling-plate radius";
  input Real l(unit = "m") "Arm length (of this leg)";
  input Real L(unit = "m") "Forearm length (of this leg)";
  input Real beta_min(unit = "rad") "Transmission angle of the stop";
  input Real k(unit = "N.m/rad") "Stiffness of the stop";
  input Real d(unit = "N.m.s/rad") "Damping of the stop";
  input Real ramp(unit = "rad") "Penetration over which the damping rises from 0 to d";
  output Real F[3](each unit = "N") "Force of the stop on the plate";
protected
  Real dd[3] "B - A";
  Real r[3] "dA/dq";
  Real s[3] "d2A/dq2";
  Real D "dd . r";
  Real sg;
  Real mu "Transmission |dd . r| / (l L) = sin(beta)";
  Real p(unit = "rad") "Penetration beta_min - beta";
  Real g[3](each unit = "1/m") "dbeta/dx";
  Real pdot(unit = "rad/s");
algorithm
  // As the C FMU (fmu/src/r4_plant.h, r4_kinematics.c): beta = asin(|dd . r| / (l L)), the angle
  // between the forearm and the plane normal to the elbow's path (0: stretched or folded leg);
  // d(dd . r)/dx = r + J (s . dd - l^2), J = dd / (dd . r); f = k p + d min(1, p / ramp) dp/dt,
  // clipped at 0; F = f dbeta/dx. A function: its branches generate no events.
  dd := x + (rtp - rb - l*cos(q))*u + {0, 0, l*sin(q)};
  r := l*(-sin(q)*u - {0, 0, cos(q)});
  s := l*(-cos(q)*u + {0, 0, sin(q)});
  D := dd*r;
  sg := if D > 0 then 1 else -1;
  mu := sg*D/(l*L);
  F := {0, 0, 0};
  if mu < sin(beta_min) then
    p := beta_min - atan2(mu, sqrt(1 - mu*mu));
    g := sg*(r + dd/D*(s*dd - l*l))/(l*L*sqrt(1 - mu*mu));
    pdot := -(g*v);
    F := max(0, k*p + d*min(1, p/ramp)*pdot)*g;
  end if;
end elbowStopForce;
