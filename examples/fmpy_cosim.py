"""A user's own co-simulation loop: fmpy's FMU2Slave steps the R4 plant FMU every 0.1 ms and
a controller of r4cosim closes the loop. (r4cosim's host does the same about 100x faster.)"""
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from r4cosim.controllers import make_controller
from r4cosim.fmu.build import ensure_fmu
from r4cosim.host.trajectories import spiral

fmu = str(ensure_fmu("R4Simplified"))        # builds the FMU from its C sources on first use
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
plant = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="mine")
plant.instantiate()
plant.setupExperiment(startTime=0.0)
plant.enterInitializationMode()
plant.exitInitializationMode()

h = 1e-4                                     # s, the paper's 10 kHz control period
traj = spiral(h, t_end=4.0)                  # eq. 41, first 4 s
ctrl = make_controller("pid", Kp=8000, Ki=600, Kd=40)   # Cartesian PID, eq. 3, Table III
ctrl.reset(h, X0=traj.Xd[0])
ref = ctrl.reference(traj)                   # rows: Xd, Xd_dot, Xd_ddot, qd, qdd_d at t_k, t_k+1
tau, sig = np.zeros(4), np.zeros(3)
vr_q = [vr[f"q[{i}]"] for i in range(1, 5)]
vr_tau = [vr[f"tau[{i}]"] for i in range(1, 5)]
vr_x = [vr[f"x[{i}]"] for i in range(1, 4)]
err = []
for k in range(traj.t.size - 1):
    q = np.array(plant.getReal(vr_q))        # encoders at t_k
    ctrl.step(k, k * h, q, ref[k], tau, sig)  # torque from q(t_k) ...
    plant.setReal(vr_tau, list(tau))
    plant.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)  # ... held over [t_k, t_k+1]
    err.append(traj.Xd[k + 1] - np.array(plant.getReal(vr_x)))
plant.terminate()
plant.freeInstance()
e = np.array(err)[traj.t[1:] >= 3.0]
print(f"RMSE over [3, 4] s: {1e3 * np.sqrt(np.sum(np.mean(e ** 2, axis=0))):.3f} mm")
