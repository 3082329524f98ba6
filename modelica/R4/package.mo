within;
package R4 "R4 parallel robot (Sartori Natal, Chemori, Pierrot, IEEE TCST 2015): kinematics and the simplified plant of eq. 1"
  constant Real pi = 3.141592653589793 "Own constant, so the package needs no Modelica Standard Library";

  type Length = Real(final quantity = "Length", final unit = "m");
  type Velocity = Real(final quantity = "Velocity", final unit = "m/s");
  type Acceleration = Real(final quantity = "Acceleration", final unit = "m/s2");
  type Angle = Real(final quantity = "Angle", final unit = "rad", displayUnit = "deg");
  type AngularVelocity = Real(final quantity = "AngularVelocity", final unit = "rad/s");
  type Torque = Real(final quantity = "Torque", final unit = "N.m");
  type Mass = Real(final quantity = "Mass", final unit = "kg", min = 0);
  type MomentOfInertia = Real(final quantity = "MomentOfInertia", final unit = "kg.m2", min = 0);

  annotation(Documentation(info = "<html>
<p>Conventions (the README's plant contract; docs/interpretation.md): four identical Delta-type legs,
arm i in the vertical plane at alpha_i = (i-1) pi/2 about z, u_i = (cos alpha_i, sin alpha_i, 0);
base joint A0_i = rb u_i; elbow A_i = A0_i + l (cos q_i u_i - sin q_i e_z) (q_i measured downward
from horizontal); plate joint B_i = X + rtp u_i; constraint |B_i - A_i| = L.
Plate translates only; +z is up; home position (0, 0, -0.55) m.</p>
<p>The package is self-contained (no Modelica Standard Library) so that rumoca, which bundles
none, can simulate it; OpenModelica exports it as an FMU with export_fmu.mos.</p>
</html>"));
end R4;
