"""Small helpers to drive a built plant FMU in tests: fmpy instances whose log messages are
captured, and the value references by name. Not used by the host."""

from __future__ import annotations

from dataclasses import dataclass, field

from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy import calloc, free

__all__ = ["Instance", "open_instance", "open_loop", "TAU", "Q", "W", "X", "V", "A", "TA", "XS"]


def _names(base, n):
    return [f"{base}[{i}]" for i in range(1, n + 1)]


#: the contract's array variables by element (the plant contract, README), for tests that address them
TAU, Q, W, TA = _names("tau", 4), _names("q", 4), _names("w", 4), _names("tau_applied", 4)
X, V, A, XS = _names("x", 3), _names("v", 3), _names("a", 3), _names("x_start", 3)


@dataclass
class Instance:
    """An fmpy FMU2Slave / FMU2Model with the messages it logged (``log``: (status, message))."""

    fmu: object
    vr: dict
    md: object
    log: list = field(default_factory=list)
    _keep: object = None  # the ctypes callbacks must outlive the instance

    def messages(self) -> str:
        return "\n".join(m for _, m in self.log)

    def refs(self, *names):
        return [self.vr[n] for n in names]

    def get(self, *names):
        return self.fmu.getReal(self.refs(*names))

    def set(self, names, values):
        self.fmu.setReal(self.refs(*names), [float(x) for x in values])


_cache = {}


def open_instance(fmu_path, kind="cs", name="test", start=None, initialize=True) -> Instance:
    """Instantiate the FMU (``kind`` "cs" or "me"), set ``start`` values (name -> value) in
    initialization mode and, if ``initialize``, leave initialization mode."""
    key = str(fmu_path)
    if key not in _cache:
        _cache[key] = (read_model_description(key), extract(key))
    md, unzipdir = _cache[key]
    vr = {v.name: v.valueReference for v in md.modelVariables}
    log = []

    def logger(env, instance_name, status, category, message):
        log.append((status, message.decode("utf-8", "replace")))

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    cls = FMU2Slave if kind == "cs" else FMU2Model
    ident = (md.coSimulation if kind == "cs" else md.modelExchange).modelIdentifier
    fmu = cls(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=ident, instanceName=name)
    fmu.instantiate(callbacks=cb)
    inst = Instance(fmu, vr, md, log, (cb, logger))
    if start is not None or initialize:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        for k, v in (start or {}).items():
            fmu.setReal([vr[k]], [float(v)])
        if initialize:
            fmu.exitInitializationMode()
    return inst


def open_loop(fmu_path, taus, h, outputs, reals=None, integers=None, every=1, stop_time=None,
              name="open-loop"):
    """Step an FMU open loop: torque row k of ``taus`` (N, 4) held over [k h, (k+1) h].

    ``reals`` / ``integers`` (name -> value) are set before initialization. Returns an
    (N // every + 1, len(outputs)) array of the outputs at t = 0, every h, 2 every h, ...
    """
    import numpy as np
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu_path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    vr_tau = [vr[f"tau[{i}]"] for i in range(1, 5)]
    vr_out = [vr[n] for n in outputs]
    n_steps = len(taus)
    out = np.empty((n_steps // every + 1, len(outputs)))
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0, stopTime=stop_time)
        if reals:
            fmu.setReal([vr[n] for n in reals], [float(v) for v in reals.values()])
        if integers:
            fmu.setInteger([vr[n] for n in integers], [int(v) for v in integers.values()])
        fmu.setReal(vr_tau, list(taus[0]))
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        out[0] = fmu.getReal(vr_out)
        for k in range(n_steps):
            fmu.setReal(vr_tau, list(taus[k]))
            fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            if (k + 1) % every == 0:
                out[(k + 1) // every] = fmu.getReal(vr_out)
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return out
