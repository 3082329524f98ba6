"""Loading a plant FMU: the contract check, parameters and the FMI entry points of the loop.

This module is the host's only FMI glue. fmpy does the unzipping, the XML parsing and the
instantiation (``read_model_description``, ``extract``, ``FMU2Slave``); what we add is the
contract of shared/spec/PLANT_CONTRACT.md, a logger that keeps the FMU's messages so that an
error can be reported with the FMU's own words, and plain ctypes prototypes of the four
functions the 10 kHz loop calls (pointers as ``void*`` so that compiled and Python code can
both pass numpy buffers).
"""

import atexit
import ctypes
import math
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field

from r4cosim.host.errors import ContractError, ConfigError, PlantError

__all__ = ["Plant", "check_contract", "resolve_plant", "REQUIRED", "OPTIONAL", "PLANTS"]

#: Built-in plant names accepted by ``--plant`` and the FMU model they build (FMI 2.0).
PLANTS = {"simplified": "R4Simplified", "highfidelity": "R4HighFidelity"}
#: the same plants as FMI 3.0 co-simulation FMUs, from the same C sources
PLANTS_FMI3 = {f"{name}-fmi3": model for name, model in PLANTS.items()}

REQUIRED = {**{f"tau[{i}]": "input" for i in range(1, 5)},
            **{f"q[{i}]": "output" for i in range(1, 5)}}
OPTIONAL = {"m_payload": "input",
            **{f"w[{i}]": "output" for i in range(1, 5)},
            **{f"x[{i}]": "output" for i in range(1, 4)},
            **{f"v[{i}]": "output" for i in range(1, 4)},
            **{f"a[{i}]": "output" for i in range(1, 4)},
            **{f"tau_applied[{i}]": "output" for i in range(1, 5)},
            **{f"x_start[{i}]": "parameter" for i in range(1, 4)}}
#: Groups of optional variables that are used only when the whole group is there.
GROUPS = {"w": 4, "x": 3, "v": 3, "a": 3, "tau_applied": 4, "x_start": 3}


def _is_fmi3(md):
    return str(md.fmiVersion).startswith("3.")


def _record(log, status, category, message):
    """Keep one FMU log message (FMI 2 and 3 loggers)."""
    log.append((int(status), (category or b"").decode("utf-8", "replace"),
                (message or b"").decode("utf-8", "replace")))
    del log[:-200]   # keep the last messages only: a chatty FMU must not grow memory


def resolve_plant(plant):
    """Path of the FMU for ``--plant``: a built-in name (built on first use) or a file path."""
    if plant is None:
        plant = "simplified"
    if plant in PLANTS or plant in PLANTS_FMI3:
        from r4cosim.fmu.build import ensure_fmu
        if plant in PLANTS:
            return str(ensure_fmu(PLANTS[plant]))
        return str(ensure_fmu(PLANTS_FMI3[plant], fmi_version="3.0"))
    if not os.path.exists(plant):
        raise PlantError(f"plant FMU '{plant}' not found: give an existing .fmu file or one of "
                         f"{', '.join([*PLANTS, *PLANTS_FMI3])}")
    if os.path.isdir(plant):
        raise PlantError(f"plant '{plant}' is a folder: give the .fmu file")
    return os.path.abspath(plant)


#: FMUs already unzipped in this process: (path, mtime, size) -> (description, members, folder).
#: A sweep or `r4 reproduce` opens the same FMU for every run; unzipping and parsing it each time
#: cost 20 ms of a 45 ms pick-and-place run. The folders go when the process ends.
_EXTRACTED = {}


def _extract(path):
    from fmpy import extract
    d = tempfile.mkdtemp(prefix="r4fmu_")
    extract(path, d)
    return d


def _extracted(path):
    """(model description, member names, unzipped folder) of an FMU, unzipped once per process."""
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_mtime_ns, st.st_size)
    hit = _EXTRACTED.get(key)
    if hit is None:
        md, names = _read_description(path)
        if check_contract(md, path):
            return md, names, None           # refused by the caller; nothing to keep
        hit = _EXTRACTED[key] = (md, names, _extract(path))
    return hit


@atexit.register
def _remove_extracted():
    for _, _, d in _EXTRACTED.values():
        shutil.rmtree(d, ignore_errors=True)


def _read_description(path):
    from fmpy import read_model_description
    if not zipfile.is_zipfile(path):
        raise PlantError(f"plant '{path}' is not an FMU: not a zip archive")
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            bad = z.testzip()
    except (zipfile.BadZipFile, OSError) as e:
        raise PlantError(f"plant '{path}' is a corrupt FMU archive: {e}") from None
    if bad is not None:
        raise PlantError(f"plant '{path}' is a corrupt FMU archive: member {bad} fails its checksum")
    if "modelDescription.xml" not in names:
        raise PlantError(f"plant '{path}' has no modelDescription.xml: not an FMU")
    version = _fmi_version(path)
    if version is not None and not (version == "2.0" or version.startswith("3.")):
        # fmpy parses FMI 1.0 descriptions differently and fails with an unrelated message
        raise PlantError(f"plant '{path}' is an FMI {version} FMU: the host steps FMI 2.0 co-simulation FMUs; "
                         "export the model as FMI 2.0")
    try:
        return read_model_description(path, validate=False), names
    except Exception as e:  # fmpy raises plain Exceptions for bad XML
        raise PlantError(f"plant '{path}' has an unreadable modelDescription.xml: {e}") from None


def _fmi_version(path):
    """The fmiVersion attribute of modelDescription.xml, or None if it cannot be read."""
    import re
    try:
        with zipfile.ZipFile(path) as z:
            head = z.read("modelDescription.xml")[:4096].decode("utf-8", "replace")
    except (zipfile.BadZipFile, OSError, KeyError):
        return None
    m = re.search(r"<fmiModelDescription\b[^>]*?\bfmiVersion\s*=\s*[\"']([^\"']*)[\"']", head, re.S)
    return m.group(1) if m else None


def check_contract(md, path="<fmu>"):
    """Problems (list of str) that keep the host from stepping this model description."""
    problems = []
    if md.fmiVersion not in ("2.0",) and not str(md.fmiVersion).startswith("3."):
        problems.append(f"FMI version {md.fmiVersion} (needs 2.0 or 3.0)")
    if md.coSimulation is None:
        problems.append("no co-simulation interface (Model Exchange only; needs FMI co-simulation)")
    byname = {v.name: v for v in md.modelVariables}
    real_types = ("Real", "Float64")
    for name, causality in REQUIRED.items():
        v = byname.get(name)
        if v is None:
            problems.append(f"missing {name} ({causality})")
        elif v.causality != causality:
            problems.append(f"{name} is {v.causality}, must be {causality}")
        elif v.type not in real_types:
            problems.append(f"{name} is {v.type}, must be Real")
    for name, causality in OPTIONAL.items():
        v = byname.get(name)
        if v is None:
            continue
        if v.causality != causality:
            problems.append(f"{name} is {v.causality}, must be {causality}")
        elif v.type not in real_types:
            problems.append(f"{name} is {v.type}, must be Real")
    return problems


@dataclass
class ParameterInfo:
    name: str
    type: str
    start: object
    unit: str | None
    description: str | None
    variability: str
    vr: int


@dataclass
class Plant:
    """One instantiated plant FMU, ready for the loop.

    Use :meth:`open` to load by path; :meth:`close` frees it (also on garbage collection).
    """
    path: str
    md: object = None
    unzipdir: str = None
    slave: object = None
    vr: dict = field(default_factory=dict)
    optional: set = field(default_factory=set)
    parameters: dict = field(default_factory=dict)
    log: list = field(default_factory=list)
    _callbacks: object = None

    # ------------------------------------------------------------------ loading
    @classmethod
    def open(cls, path, instance_name="r4"):
        md, names, unzipdir = _extracted(path)
        problems = check_contract(md, path)
        if problems:
            raise ContractError(f"plant FMU '{path}' does not meet the R4 plant contract: "
                                + "; ".join(problems))
        mi = md.coSimulation.modelIdentifier
        plat = "binaries/x86_64-linux/" if _is_fmi3(md) else "binaries/linux64/"
        if not any(n.startswith(plat + mi + ".so") for n in names):
            have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
            raise PlantError(f"plant FMU '{path}' has no {plat.split('/')[1]} binary {plat}{mi}.so "
                             f"(it has: {', '.join(have) or 'no binaries'}); rebuild it for this platform")
        self = cls(path=path, md=md)
        self.unzipdir = unzipdir or _extract(path)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.optional = {n for n in OPTIONAL if n in self.vr}
        self.parameters = {v.name: ParameterInfo(v.name, v.type, v.start, getattr(v, "unit", None) or
                                                 (v.declaredType.unit if getattr(v, "declaredType", None) else None),
                                                 v.description, v.variability, v.valueReference)
                           for v in md.modelVariables if v.causality == "parameter"}
        self._instantiate(instance_name)
        return self

    def has(self, group):
        """True if every element of an optional group (``x``, ``w``, ``tau_applied``...) exists."""
        if group == "m_payload":
            return "m_payload" in self.optional
        return all(f"{group}[{i}]" in self.optional for i in range(1, GROUPS[group] + 1))

    def _load_slave(self, cls, instance_name):
        try:
            self.slave = cls(guid=self.md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        except Exception as e:
            raise PlantError(f"plant FMU '{self.path}': its binary fails to load: {e}") from None

    @property
    def call_names(self):
        """The FMI function names the loop calls on this FMU, for error messages."""
        if self.fmi3:
            return {"set_real": "fmi3SetFloat64", "get_real": "fmi3GetFloat64", "do_step": "fmi3DoStep"}
        return {"set_real": "fmi2SetReal", "get_real": "fmi2GetReal", "do_step": "fmi2DoStep"}

    @property
    def fmi3(self):
        """True for an FMI 3.0 plant (FMU3Slave, fmi3* entry points), False for FMI 2.0."""
        return _is_fmi3(self.md)

    def _instantiate3(self, instance_name):
        from fmpy.fmi3 import FMU3Slave
        log = self.log

        def logger(env, status, category, message):
            _record(log, status, category, message)

        self._load_slave(FMU3Slave, instance_name)
        try:
            self.slave.instantiate(visible=False, loggingOn=False, eventModeUsed=False, earlyReturnAllowed=False,
                                   logMessage=logger)   # fmpy keeps the callback alive
        except Exception:
            raise PlantError(f"plant FMU '{self.path}': fmi3InstantiateCoSimulation failed"
                             f"{self.last_message(': ')}") from None

    def _instantiate(self, instance_name):
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, \
            fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
        from fmpy import calloc, free
        if self.fmi3:
            return self._instantiate3(instance_name)
        if self.md.fmiVersion != "2.0":
            raise PlantError(f"plant FMU '{self.path}' is FMI {self.md.fmiVersion}: this host steps FMI 2.0 FMUs")
        log = self.log

        def logger(env, name, status, category, message):
            _record(log, status, category, message)

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # formatting of variadic messages is a nicety, not a requirement
            pass
        self._callbacks = cb
        self._load_slave(FMU2Slave, instance_name)
        try:
            self.slave.instantiate(callbacks=cb, loggingOn=False)
        except Exception:  # fmpy's exception says only the status; the FMU's log says why
            raise PlantError(f"plant FMU '{self.path}': fmi2Instantiate failed{self.last_message(': ')}") from None

    def last_message(self, prefix=""):
        """The FMU's last error or warning message, for error reports."""
        errs = [msg for status, cat, msg in self.log if status >= 1]
        if errs:
            # "... (see the previous message)", "... named above": the earlier message holds the
            # cause (e.g. the parameter's name); follow such references back, at most 3 messages
            chain = [errs[-1]]
            while (len(chain) < 3 and len(errs) > len(chain)
                   and any(ref in chain[0] for ref in ("previous message", "named above"))):
                chain.insert(0, errs[-1 - len(chain)])
            return prefix + "; ".join([m.rstrip(". ") for m in chain[:-1]] + [chain[-1]])
        return prefix + self.log[-1][2] if self.log else ""

    # ------------------------------------------------------------------ parameters
    def set_parameters(self, values):
        """Set parameters by name before initialization; unknown names refused with the list."""
        for name, value in values.items():
            info = self.parameters.get(name)
            if info is None:
                raise ConfigError(f"unknown plant parameter '{name}'; valid: {', '.join(sorted(self.parameters))}")
            try:
                if info.type in ("Real", "Float64"):
                    val = float(value)
                    if not math.isfinite(val):
                        raise ValueError
                    vr, v = (ctypes.c_uint * 1)(info.vr), (ctypes.c_double * 1)(val)
                    st = (self.slave.fmi3SetFloat64(self.slave.component, vr, 1, v, 1) if self.fmi3
                          else self.slave.fmi2SetReal(self.slave.component, vr, 1, v))
                    self._check(st, f"setting {name} = {val}")
                elif info.type == "Integer":
                    self.slave.setInteger([info.vr], [int(value)])
                elif info.type == "Int32":
                    self.slave.setInt32([info.vr], [int(value)])
                elif info.type == "Boolean":
                    self.slave.setBoolean([info.vr], [str(value).lower() in ("1", "true", "yes")])
                else:
                    raise ConfigError(f"plant parameter '{name}' has type {info.type}, which --param does not set")
            except (ValueError, TypeError):
                raise ConfigError(f"plant parameter '{name}' needs a finite number, got '{value}'") from None
            except PlantError:
                raise
            except Exception:  # the FMU's log says why
                raise ConfigError(f"plant refused parameter {name} = {value}{self.last_message(': ')}") from None

    def _check(self, status, what):
        if status > 1:
            raise PlantError(f"plant FMU refused {what}{self.last_message(': ')}")
        return status

    def initialize(self, start_time=0.0):
        s = self.slave
        try:
            if self.fmi3:
                s.enterInitializationMode(startTime=start_time)
            else:
                s.setupExperiment(startTime=start_time)
                s.enterInitializationMode()
            s.exitInitializationMode()
        except Exception:
            raise PlantError(f"plant FMU '{os.path.basename(self.path)}' failed to initialize"
                             f"{self.last_message(': ')}") from None

    def get_reals(self, names):
        vrs = [self.vr[n] for n in names]
        return list(self.slave.getFloat64(vrs) if self.fmi3 else self.slave.getReal(vrs))

    # ------------------------------------------------------------------ loop entry points
    def entry_points(self):
        """ctypes functions (set_real, get_real, do_step, get_integer) with void* pointers.

        ``dll[name]`` makes new function objects, so fmpy's own prototypes stay untouched.
        FMI 3.0: fmi3SetFloat64, fmi3GetFloat64, fmi3DoStep, fmi3GetInt32 with their standard
        signatures (the loop's helpers tell the versions apart by the number of arguments).
        """
        dll = self.slave.dll
        vp, sz, i32, dbl = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int32, ctypes.c_double
        if self.fmi3:
            set_real = dll["fmi3SetFloat64"]; set_real.argtypes = [vp, vp, sz, vp, sz]; set_real.restype = i32
            get_real = dll["fmi3GetFloat64"]; get_real.argtypes = [vp, vp, sz, vp, sz]; get_real.restype = i32
            get_int = dll["fmi3GetInt32"]; get_int.argtypes = [vp, vp, sz, vp, sz]; get_int.restype = i32
            # fmi3Boolean noSetFMUStatePriorToCurrentPoint passed as a 32-bit 1 (a valid C bool in any ABI)
            do_step = dll["fmi3DoStep"]; do_step.argtypes = [vp, dbl, dbl, i32, vp, vp, vp, vp]
            do_step.restype = i32
            return set_real, get_real, do_step, get_int
        set_real = dll["fmi2SetReal"]; set_real.argtypes = [vp, vp, sz, vp]; set_real.restype = i32
        get_real = dll["fmi2GetReal"]; get_real.argtypes = [vp, vp, sz, vp]; get_real.restype = i32
        get_int = dll["fmi2GetInteger"]; get_int.argtypes = [vp, vp, sz, vp]; get_int.restype = i32
        do_step = dll["fmi2DoStep"]; do_step.argtypes = [vp, dbl, dbl, i32]; do_step.restype = i32
        return set_real, get_real, do_step, get_int

    @property
    def component(self):
        return self.slave.component or 0

    def identity(self):
        md = self.md
        return {"path": self.path, "modelName": md.modelName, "guid": md.guid, "fmiVersion": md.fmiVersion,
                "generationTool": md.generationTool, "generationDateAndTime": md.generationDateAndTime,
                "optional_variables": sorted(self.optional)}

    def close(self):
        if self.slave is not None:
            try:
                self.slave.terminate()
            except Exception:
                pass
            try:
                self.slave.freeInstance()
            except Exception:
                pass
            self.slave = None
        # the unzipped folder belongs to the process-wide cache (_EXTRACTED), not to this instance

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
