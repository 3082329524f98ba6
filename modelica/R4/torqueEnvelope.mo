within R4;
function torqueEnvelope "Clip a commanded motor torque to the torque-speed envelope at speed w"
  input Real tau(unit = "N.m") "Commanded torque";
  input Real w(unit = "rad/s") "Motor (arm) speed";
  input Real tau_peak(unit = "N.m") "Peak torque";
  input Real w_corner(unit = "rad/s") "Speed up to which the peak torque is available";
  input Real w_max(unit = "rad/s") "Speed at which no motoring torque is left";
  output Real tau_applied(unit = "N.m") "Applied torque";
protected
  Real tau_avail(unit = "N.m") "Available torque in the direction of tau";
  Real wa(unit = "rad/s") "|w|";
algorithm
  // Interpretation (docs/interpretation.md): motoring (tau*w > 0): tau_peak up to w_corner,
  // then falling linearly to 0 at w_max, 0 above; braking or at rest: tau_peak only.
  // A function: its branches generate no events (as in the C FMU, evaluated at every stage).
  wa := abs(w);
  if tau*w > 0 then
    if wa <= w_corner then
      tau_avail := tau_peak;
    elseif wa < w_max then
      tau_avail := tau_peak*(w_max - wa)/(w_max - w_corner);
    else
      tau_avail := 0;
    end if;
  else
    tau_avail := tau_peak;
  end if;
  tau_applied := max(-tau_avail, min(tau_avail, tau));
end torqueEnvelope;
