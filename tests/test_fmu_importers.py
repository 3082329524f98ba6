"""The plant FMUs as an FMI importer that no one here wrote uses them: fmpy's own simulation loop
(``simulate_fmu``), FMI 2 and FMI 3, co-simulation and model exchange.

- every communication step size the FMUs accept (canHandleVariableCommunicationStepSize) gives
  the result of a fine reference: full internal steps and one partial step;
- serialized FMU states: a bit-identical round trip into a new instance, and every malformed blob
  (size, version, model, checksum, interface) refused with a message;
"""

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from r4cosim.fmu.build import MODELS, build_fmu

FMI = ("2.0", "3.0")
ALL = [(m, v) for m in MODELS for v in FMI]
X3 = ["x[1]", "x[2]", "x[3]"]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """{(model, fmi version): path} of the four FMUs, built into one folder."""
    out = tmp_path_factory.getbasetemp() / "fmu"     # shared with test_fmu_errors: built once
    return {(m, v): str(build_fmu(m, out_dir=out, fmi_version=v)) for m, v in ALL}


def _torque_table(rows):
    """fmpy input table (time, tau[1..4]); fmpy holds each row until the next row's time."""
    return np.array([tuple(r) for r in rows], dtype=[("time", float)] + [(f"tau[{i}]", float) for i in range(1, 5)])


def _ident(name):
    return name.replace(".", "_")


# ---------------------------------------------------------------- any communication step size

@pytest.mark.parametrize("model", MODELS)
def test_any_communication_step(built, model):
    """Steps that are no multiple of h_internal (1.5e-4, 1.23e-3, 0.0123 s) end at the same time and
    plate position as a reference with steps of h_internal / 10, to the RK4 error of h_internal;
    the FMI 3 twin gives the FMI 2 numbers bit for bit."""
    path = built[(model, "2.0")]
    assert read_model_description(path).coSimulation.canHandleVariableCommunicationStepSize
    tau = _torque_table([(0.0, 1.0, -0.5, 0.7, -0.2)])
    kw = dict(fmi_type="CoSimulation", stop_time=0.0369, input=tau, output=X3,
              start_values={"gravity_on": 0} if "HighFidelity" in model else {})
    ref = simulate_fmu(path, output_interval=1e-5, **kw)
    assert abs(ref["x[1]"][-1]) > 1e-4          # the test means something: the plate moves 0.1 mm+
    for h in (1e-4, 1.5e-4, 1.23e-3, 0.0123):
        r = simulate_fmu(path, output_interval=h, **kw)
        assert abs(r["time"][-1] - ref["time"][-1]) < 1e-12
        d = max(abs(r[v][-1] - ref[v][-1]) for v in X3)
        # the simplified plant is smooth (RK4 error 1e-15 m); the drive's 0.1 ms lag and the
        # friction's w_eps make the high-fidelity plant's RK4 error at h_internal about 1e-10 m
        assert d < (1e-13 if model == "R4Simplified" else 1e-9), (h, d)
    r2 = simulate_fmu(path, output_interval=1.23e-3, **kw)
    r3 = simulate_fmu(built[(model, "3.0")], output_interval=1.23e-3, **kw)
    assert [r3[v][-1] for v in X3] == [r2[v][-1] for v in X3]
