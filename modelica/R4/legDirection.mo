within R4;
function legDirection "Unit vector u_i = (cos alpha_i, sin alpha_i, 0) of leg i, alpha_i = (i-1) pi/2"
  input Integer i "Leg index, 1..4";
  output Real u[3] "Horizontal unit vector of leg i";
protected
  Real alpha(unit = "rad");
algorithm
  alpha := (i - 1)*R4.pi/2;
  u := {cos(alpha), sin(alpha), 0};
end legDirection;
