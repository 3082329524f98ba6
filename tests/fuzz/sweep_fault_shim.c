/* A plant that misbehaves at chosen payloads, for the sweep tests: like fault_shim.c, a shared
 * library in front of the real R4Simplified binary. It watches the values given to fmi2SetReal
 * (the m_payload input among them) and, once it has seen one of these payloads (kg), breaks the
 * next fmi2DoStep:
 *   0.777  raise(SIGSEGV)         (a plant that crashes: its process dies)
 *   0.555  never returns (pause)  (a plant that hangs, holding the caller's thread)
 *   0.333  abort()
 *   0.111  exit(0)                (a plant that ends its process "successfully")
 * Any other payload runs the real plant. Build: see tests/fuzz/tools.py (fault_fmu, source=). */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <signal.h>
#include <stdlib.h>
#include <unistd.h>
#include "fmi2Functions.h"

static int fault = 0;

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    fmi2SetRealTYPE *real = (fmi2SetRealTYPE *)dlsym(RTLD_NEXT, "fmi2SetReal");
    size_t i;
    if (!real) return fmi2Fatal;
    for (i = 0; i < nvr && value; i++) {
        if (value[i] == 0.777) fault = 1;
        else if (value[i] == 0.555) fault = 2;
        else if (value[i] == 0.333) fault = 3;
        else if (value[i] == 0.111) fault = 4;
    }
    return real(c, vr, nvr, value);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set) {
    fmi2DoStepTYPE *real = (fmi2DoStepTYPE *)dlsym(RTLD_NEXT, "fmi2DoStep");
    if (!real) return fmi2Fatal;
    if (fault == 1) raise(SIGSEGV);
    if (fault == 2) for (;;) pause();
    if (fault == 3) abort();
    if (fault == 4) exit(0);
    return real(c, t, h, no_set);
}
