"""Small helpers to drive a built plant FMU in tests: fmpy instances whose log messages are
captured, and the value references by name. Not used by the host."""

from __future__ import annotations

from dataclasses import dataclass, field

from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy import calloc, free

__all__ = ["Instance", "open_instance"]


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
