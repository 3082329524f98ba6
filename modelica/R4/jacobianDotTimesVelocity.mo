within R4;
function jacobianDotTimesVelocity "The product Jm_dot * xdot, written out (qdd = Jm xdd + Jm_dot xdot)"
  input Real x[3](each unit = "m") "Plate position";
  input Real v[3](each unit = "m/s") "Plate velocity";
  input Real q[4](each unit = "rad") "Arm angles (from inverseKinematics)";
  input Real rb(unit = "m") "Base radius";
  input Real rtp(unit = "m") "Traveling-plate radius";
  input Real l_arm(unit = "m") "Arm length";
  output Real jdv[4](each unit = "rad/s2") "Jm_dot * xdot";
protected
  Real u[3];
  Real d[3](each unit = "m") "Forearm vector B_i - A_i";
  Real r[3](each unit = "m") "dA_i/dq_i";
  Real s[3](each unit = "m") "d2A_i/dq_i2";
  Real qd(unit = "rad/s") "Arm speed";
  Real dd[3](each unit = "m/s") "Time derivative of d_i";
algorithm
  // Differentiating d_i . (v - r_i qdot_i) = 0 once more gives
  // (d_i . r_i) qdd_i = d_i . a + |dd_i|^2 - (d_i . s_i) qdot_i^2, dd_i = v - r_i qdot_i.
  // Written out because der() of the Jacobian is not available in every tool (rumoca).
  for i in 1:4 loop
    u := R4.legDirection(i);
    d := x + (rtp - rb)*u - l_arm*(cos(q[i])*u - sin(q[i])*{0, 0, 1});
    r := l_arm*(-sin(q[i])*u - cos(q[i])*{0, 0, 1});
    s := l_arm*(-cos(q[i])*u + sin(q[i])*{0, 0, 1});
    qd := (d*v)/(d*r);
    dd := v - r*qd;
    jdv[i] := (dd*dd - (d*s)*qd^2)/(d*r);
  end for;
end jacobianDotTimesVelocity;
