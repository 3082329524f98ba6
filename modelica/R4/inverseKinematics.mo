within R4;
function inverseKinematics "Arm angles q from plate position x, closed form per leg (elbow-out branch)"
  input Real x[3](each unit = "m") "Plate position";
  input Real rb(unit = "m") "Base radius";
  input Real rtp(unit = "m") "Traveling-plate radius";
  input Real l_arm(unit = "m") "Arm length";
  input Real L_forearm(unit = "m") "Forearm length";
  output Real q[4](each unit = "rad") "Arm angles, measured downward from horizontal";
protected
  Real u[3];
  Real P[3](each unit = "m") "x + (rtp - rb) u_i: plate joint relative to base joint";
  Real E(unit = "m");
  Real F(unit = "m");
  Real G(unit = "m");
algorithm
  // |P - l (cos q u - sin q e_z)|^2 = L^2  <=>  E cos q + F sin q = G, with
  // E = P.u, F = -P_z, G = (|P|^2 + l^2 - L^2) / (2 l); elbow-out branch below.
  for i in 1:4 loop
    u := R4.legDirection(i);
    P := x + (rtp - rb)*u;
    E := P*u;
    F := -P[3];
    G := (P*P + l_arm^2 - L_forearm^2)/(2*l_arm);
    q[i] := atan2(F, E) - acos(G/sqrt(E^2 + F^2));
  end for;
end inverseKinematics;
