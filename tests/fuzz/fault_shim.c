/* A faulty plant for the hardening tests: a shared library that stands in front of the real
 * R4Simplified binary (linked as a dependency, so every FMI function it does not define is the
 * real one) and breaks two of them after FAULT_AFTER calls of fmi2DoStep:
 *   FAULT_MODE 1: fmi2GetReal returns NaN in its first value (fmi2OK)  -> "NaN in the outputs"
 *   FAULT_MODE 2: fmi2DoStep returns fmi2Discard
 *   FAULT_MODE 3: fmi2DoStep returns fmi2Error
 *   FAULT_MODE 4: fmi2GetReal writes one value past the caller's array (a memory bug on purpose,
 *                 to show that the sanitized fuzz driver reports what it should)
 * and plants that misbehave as a host must survive (tests/test_results_safety.py), in the
 * fmi2DoStep after FAULT_AFTER good ones unless said otherwise:
 *   FAULT_MODE 5: a segfault (a write through a null pointer)     6: abort()
 *   FAULT_MODE 7: exit(0)                                         8: never returns
 *   FAULT_MODE 9: returns -5 (outside the fmi2Status enumeration) 10: returns fmi2Pending
 *   FAULT_MODE 11: a segfault in fmi2Instantiate
 *   FAULT_MODE 12: fmi2ExitInitializationMode returns -5
 *   FAULT_MODE 13: fmi2Instantiate forks a helper process that lives 40 s (never exec'd: it
 *                  holds every descriptor of its parent, the host's result pipe too)
 *   FAULT_MODE 14: fmi2GetReal before the first doStep logs why and returns fmi2Error
 *   FAULT_MODE 15: fmi2Terminate never returns
 * Build: cc -shared -fPIC -DFAULT_MODE=1 -DFAULT_AFTER=500 fault_shim.c -L<dir> -l:real.so
 *        -Wl,-rpath,'$ORIGIN' -ldl   (see tests/fuzz/tools.py) */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <stdlib.h>
#include <unistd.h>
#include "fmi2Functions.h"

#ifndef FAULT_MODE
#define FAULT_MODE 1
#endif
#ifndef FAULT_AFTER
#define FAULT_AFTER 500
#endif

static long n_steps = 0;
static fmi2CallbackLogger logger = 0;
static fmi2ComponentEnvironment logger_env = 0;

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    fmi2InstantiateTYPE *real = (fmi2InstantiateTYPE *)dlsym(RTLD_NEXT, "fmi2Instantiate");
    n_steps = 0;
    if (cb) { logger = cb->logger; logger_env = cb->componentEnvironment; }
    if (FAULT_MODE == 11) *(volatile int *)0 = 1;
    if (FAULT_MODE == 13 && fork() == 0) { sleep(40); _exit(0); }
    return real ? real(name, type, guid, res, cb, vis, log) : NULL;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set) {
    fmi2DoStepTYPE *real = (fmi2DoStepTYPE *)dlsym(RTLD_NEXT, "fmi2DoStep");
    if (!real) return fmi2Fatal;
    n_steps++;
    if (FAULT_MODE == 2 && n_steps > FAULT_AFTER) return fmi2Discard;
    if (FAULT_MODE == 3 && n_steps > FAULT_AFTER) return fmi2Error;
    if (n_steps > FAULT_AFTER) {
        if (FAULT_MODE == 5) *(volatile int *)0 = 1;
        if (FAULT_MODE == 6) abort();
        if (FAULT_MODE == 7) exit(0);
        if (FAULT_MODE == 8) for (;;) sleep(1);
        if (FAULT_MODE == 9) return (fmi2Status)-5;
        if (FAULT_MODE == 10) return fmi2Pending;
    }
    return real(c, t, h, no_set);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    fmi2ExitInitializationModeTYPE *real =
        (fmi2ExitInitializationModeTYPE *)dlsym(RTLD_NEXT, "fmi2ExitInitializationMode");
    if (!real) return fmi2Fatal;
    if (FAULT_MODE == 12) return (fmi2Status)-5;
    return real(c);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    fmi2GetRealTYPE *real = (fmi2GetRealTYPE *)dlsym(RTLD_NEXT, "fmi2GetReal");
    fmi2Status s;
    if (!real) return fmi2Fatal;
    if (FAULT_MODE == 14 && n_steps == 0) {
        if (logger) logger(logger_env, "r4", fmi2Error, "logError", "shim: output q[1] cannot be computed here");
        return fmi2Error;
    }
    s = real(c, vr, nvr, value);
    if (FAULT_MODE == 1 && n_steps >= FAULT_AFTER && s <= fmi2Warning && nvr > 0 && value) value[0] = NAN;
    if (FAULT_MODE == 4 && n_steps >= FAULT_AFTER && s == fmi2OK && nvr > 0 && value) value[nvr] = 0.0;
    return s;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    fmi2TerminateTYPE *real = (fmi2TerminateTYPE *)dlsym(RTLD_NEXT, "fmi2Terminate");
    if (!real) return fmi2Fatal;
    if (FAULT_MODE == 15) for (;;) sleep(1);
    return real(c);
}
