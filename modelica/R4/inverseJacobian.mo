within R4;
function inverseJacobian "Inverse Jacobian Jm (4 x 3), qdot = Jm xdot; row i = d_i^T / (d_i . r_i)"
  input Real x[3](each unit = "m") "Plate position";
  input Real q[4](each unit = "rad") "Arm angles (from inverseKinematics)";
  input Real rb(unit = "m") "Base radius";
  input Real rtp(unit = "m") "Traveling-plate radius";
  input Real l_arm(unit = "m") "Arm length";
  output Real Jm[4, 3](each unit = "rad/m") "Inverse Jacobian";
protected
  Real u[3];
  Real d[3](each unit = "m") "Forearm vector B_i - A_i";
  Real r[3](each unit = "m") "dA_i/dq_i";
algorithm
  for i in 1:4 loop
    u := R4.legDirection(i);
    d := x + (rtp - rb)*u - l_arm*(cos(q[i])*u - sin(q[i])*{0, 0, 1});
    r := l_arm*(-sin(q[i])*u - cos(q[i])*{0, 0, 1});
    Jm[i, :] := d/(d*r);
  end for;
end inverseJacobian;
