/* fuzz_fmi2.c: drive a plant FMU's FMI 2 binary (dlopen) with long random call sequences.
 *
 *   fuzz_fmi2 MODE LIB.so GUID RESOURCE_URI N SEED
 *
 * MODE fuzz  N random FMI calls over up to 4 instances: right and wrong states, random value
 *            references and sizes (buffers allocated to the exact size, so that ASan sees any
 *            overrun), values drawn from normal ranges, NaN, inf, huge, tiny and negative numbers,
 *            NULL pointers where a caller could pass them (instance, arrays with n > 0, names,
 *            GUID, callbacks, FMU states), FMU states taken, restored and freed.
 *      cycles   N instantiate / set up / initialize / 10 steps / terminate / free cycles
 *      many     N instances at once, each initialized and stepped 1000 times, then all freed
 * Build it with -fsanitize=address,undefined and load an FMU built the same way (see tools.py).
 * It prints key=value lines: calls, per-status counts, crashes are the sanitizer's business;
 * live_allocs (FMU allocations through the callbacks not freed at the end) and RSS in kB.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

/* ------------------------------------------------------------------ the library */
#define FNS(X)                                                                                     \
    X(GetTypesPlatform) X(GetVersion) X(SetDebugLogging) X(Instantiate) X(FreeInstance)            \
    X(SetupExperiment) X(EnterInitializationMode) X(ExitInitializationMode) X(Terminate) X(Reset)  \
    X(GetReal) X(GetInteger) X(GetBoolean) X(GetString) X(SetReal) X(SetInteger) X(SetBoolean)    \
    X(SetString) X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) X(SerializedFMUstateSize)           \
    X(SerializeFMUstate) X(DeSerializeFMUstate) X(GetDirectionalDerivative)                        \
    X(SetRealInputDerivatives) X(GetRealOutputDerivatives) X(DoStep) X(CancelStep) X(GetStatus)    \
    X(GetRealStatus) X(GetIntegerStatus) X(GetBooleanStatus) X(GetStringStatus) X(EnterEventMode)  \
    X(NewDiscreteStates) X(EnterContinuousTimeMode) X(CompletedIntegratorStep) X(SetTime)          \
    X(SetContinuousStates) X(GetDerivatives) X(GetEventIndicators) X(GetContinuousStates)          \
    X(GetNominalsOfContinuousStates)

#define DECL(n) static fmi2##n##TYPE *f##n;
FNS(DECL)

static void load(const char *path)
{
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        exit(2);
    }
#define LOAD(n)                                                         \
    f##n = (fmi2##n##TYPE *)dlsym(h, "fmi2" #n);                        \
    if (!f##n) {                                                        \
        fprintf(stderr, "missing symbol fmi2" #n "\n");                 \
        exit(2);                                                        \
    }
    FNS(LOAD)
}

/* ------------------------------------------------------------------ callbacks */
static long live_allocs = 0, n_log = 0;
static size_t log_bytes = 0;

static void *cb_alloc(size_t n, size_t size)
{
    void *p = calloc(n ? n : 1, size ? size : 1);
    if (p) live_allocs++;
    return p;
}

static void cb_free(void *p)
{
    if (p) live_allocs--;
    free(p);
}

static void cb_log(fmi2ComponentEnvironment env, fmi2String name, fmi2Status st, fmi2String cat,
                   fmi2String fmt, ...)
{
    char buf[2048];
    va_list ap;
    (void)env; (void)name; (void)st; (void)cat;
    if (!fmt) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);   /* formats every message: bad format arguments show */
    va_end(ap);
    n_log++;
    log_bytes += strlen(buf);
}

static const fmi2CallbackFunctions CB = {cb_log, cb_alloc, cb_free, NULL, NULL};
static const fmi2CallbackFunctions CB_NOLOG = {NULL, cb_alloc, cb_free, NULL, NULL};

/* ------------------------------------------------------------------ random numbers */
static uint64_t rng_s = 88172645463325252ULL;
static uint64_t rnd(void)
{
    rng_s ^= rng_s << 13; rng_s ^= rng_s >> 7; rng_s ^= rng_s << 17;
    return rng_s;
}
static int ri(int n) { return (int)(rnd() % (uint64_t)n); }
static double ru(void) { return (double)(rnd() >> 11) * (1.0 / 9007199254740992.0); }

static double rval(void)
{
    switch (ri(16)) {
    case 0: return NAN;
    case 1: return INFINITY;
    case 2: return -INFINITY;
    case 3: return 1e308 * (ri(2) ? 1 : -1);
    case 4: return 5e-324;
    case 5: return -0.0;
    case 6: return (ru() - 0.5) * 1e9;
    case 7: return -ru() * 10.0;
    case 8: { uint64_t b = rnd(); double d; memcpy(&d, &b, sizeof d); return d; }   /* any bit pattern */
    default: return (ru() - 0.5) * 2.0;   /* torques of a few N.m, masses, lengths */
    }
}

/* the plant's value references (fmu/README.md), and some that do not exist */
static const fmi2ValueReference VRS[] = {1, 2, 3, 4, 5, 10, 11, 12, 13, 14, 15, 16, 17, 20, 21, 22, 23, 24, 25,
                                         26, 27, 28, 30, 31, 32, 33, 40, 50, 51, 52, 53, 54, 55, 100, 101, 102,
                                         110, 111, 112, 113, 120, 121, 122, 123, 130, 131, 132, 140, 150, 151};
#define NVRS (sizeof VRS / sizeof VRS[0])
static fmi2ValueReference rvr(void)
{
    switch (ri(10)) {
    case 0: return (fmi2ValueReference)rnd();
    case 1: return (fmi2ValueReference)ri(300);
    case 2: return 0xFFFFFFFFu;
    default: return VRS[ri(NVRS)];
    }
}

static size_t rsize(void)
{
    switch (ri(8)) {
    case 0: return 0;
    case 1: return (size_t)ri(200);
    default: return 1 + (size_t)ri(8);
    }
}

/* ------------------------------------------------------------------ instances */
#define NI 4
#define NS 4
typedef struct {
    fmi2Component c;
    int type;
    int inited;   /* 1 after a successful fmi2ExitInitializationMode, until reset/terminate */
    double t;
    fmi2FMUstate st[NS];
} Inst;
static Inst I[NI];
static const char *GUID, *RES;
static long calls = 0, by_status[6] = {0}, steps_ok = 0;

static void count(fmi2Status s)
{
    calls++;
    if ((int)s >= 0 && (int)s < 6) by_status[s]++;
}

static void free_inst(Inst *in)
{
    int k;
    for (k = 0; k < NS; k++)
        if (in->st[k]) { count(fFreeFMUstate(in->c, &in->st[k])); in->st[k] = NULL; }
    if (in->c) { fFreeInstance(in->c); calls++; }
    memset(in, 0, sizeof *in);
}

static void instantiate(Inst *in)
{
    const char *name = ri(20) ? "fuzz" : (ri(2) ? "" : NULL);
    const char *guid = ri(15) ? GUID : (ri(2) ? "{wrong}" : NULL);
    const fmi2CallbackFunctions *cb = ri(30) ? &CB : (ri(2) ? &CB_NOLOG : NULL);
    int type = ri(10) ? (ri(4) ? fmi2CoSimulation : fmi2ModelExchange) : ri(5) - 2;
    if (in->c) free_inst(in);
    in->c = fInstantiate(name, (fmi2Type)type, guid, ri(10) ? RES : NULL, cb, fmi2False, (fmi2Boolean)ri(2));
    calls++;
    in->type = type;
    in->t = 0.0;
}

static fmi2Component comp(Inst *in) { return ri(200) ? in->c : NULL; }

static void one_call(void)
{
    Inst *in = &I[ri(NI)];
    fmi2Component c;
    size_t n = rsize(), k;
    fmi2ValueReference *vr;
    fmi2Real *rv;
    int op;
    if (!in->c) {
        if (ri(4)) instantiate(in);
        else count(fDoStep(NULL, 0.0, 1e-4, fmi2True));
        return;
    }
    c = comp(in);
    vr = malloc((n ? n : 1) * sizeof *vr);
    rv = malloc((n ? n : 1) * sizeof *rv);
    for (k = 0; k < n; k++) { vr[k] = rvr(); rv[k] = rval(); }
    op = ri(80);   /* about half of the calls take the happy path (default), to get deep into runs */
    switch (op) {
    case 0: free_inst(in); break;
    case 1: instantiate(in); break;
    case 2: count(fSetupExperiment(c, (fmi2Boolean)ri(2), rval(), ri(4) ? 0.0 : rval(), (fmi2Boolean)ri(2),
                                   ri(2) ? 1e9 : rval())); break;
    case 3: case 4: count(fEnterInitializationMode(c)); break;
    case 5: case 6: { fmi2Status s = fExitInitializationMode(c); count(s); in->t = 0.0; if (s == fmi2OK) in->inited = 1; break; }
    case 7: count(fTerminate(c)); in->inited = 0; break;
    case 8: count(fReset(c)); in->t = 0.0; in->inited = 0; break;
    case 9: case 10: count(fSetReal(c, ri(50) ? vr : NULL, n, ri(50) ? rv : NULL)); break;
    case 11: case 12: count(fGetReal(c, ri(50) ? vr : NULL, n, ri(50) ? rv : NULL)); break;
    case 13: {
        fmi2Integer *iv = malloc((n ? n : 1) * sizeof *iv);
        for (k = 0; k < n; k++) iv[k] = (fmi2Integer)rnd();
        count(ri(2) ? fSetInteger(c, vr, n, ri(50) ? iv : NULL) : fGetInteger(c, vr, n, ri(50) ? iv : NULL));
        free(iv);
        break;
    }
    case 14: {
        fmi2Boolean *bv = malloc((n ? n : 1) * sizeof *bv);
        for (k = 0; k < n; k++) bv[k] = (fmi2Boolean)rnd();
        count(ri(2) ? fSetBoolean(c, vr, n, ri(50) ? bv : NULL) : fGetBoolean(c, vr, n, ri(50) ? bv : NULL));
        free(bv);
        break;
    }
    case 15: {
        fmi2String *sv = malloc((n ? n : 1) * sizeof *sv);
        for (k = 0; k < n; k++) sv[k] = ri(3) ? "abc" : NULL;
        count(ri(2) ? fSetString(c, vr, n, sv) : fGetString(c, vr, n, sv));
        free(sv);
        break;
    }
    case 16: { /* set the inputs to plausible values, then step: goes deep into the RK4 */
        fmi2ValueReference in_vr[5] = {1, 2, 3, 4, 5};
        fmi2Real u[5];
        for (k = 0; k < 4; k++) u[k] = ri(20) ? (ru() - 0.5) * 20.0 : rval();
        u[4] = ri(20) ? ru() * 0.5 : rval();
        count(fSetReal(c, in_vr, 5, u));
    }
    /* fall through */
    case 17: case 18: case 19: case 20: case 21: {
        double h = ri(10) ? 1e-4 * (1 + ri(ri(20) ? 3 : 100)) : rval();
        double t = in->t;
        fmi2Real tl;
        fmi2Status s;
        if (ri(4) == 0 && fGetRealStatus(in->c, fmi2LastSuccessfulTime, &tl) == fmi2OK) t = tl;
        calls++;
        if (ri(20) == 0) t = rval();
        s = fDoStep(c, t, h, (fmi2Boolean)ri(2));
        count(s);
        if (s == fmi2OK) { in->t = t + h; steps_ok++; }
        break;
    }
    case 22: { /* FMU states */
        int j = ri(NS);
        switch (ri(4)) {
        case 0: if (in->st[j]) count(fFreeFMUstate(in->c, &in->st[j])); count(fGetFMUstate(c, &in->st[j])); break;
        case 1: count(fSetFMUstate(c, ri(10) ? in->st[j] : NULL)); break;
        case 2: count(fFreeFMUstate(in->c, ri(10) ? &in->st[j] : NULL)); break;
        default: count(fGetFMUstate(c, NULL)); break;
        }
        break;
    }
    case 23: { /* serialized states: round trips, wrong sizes, one corrupted byte, restores */
        size_t sz = 0, cap;
        fmi2Byte *buf;
        fmi2FMUstate st = NULL;
        count(fSerializedFMUstateSize(c, in->st[0], ri(5) ? &sz : NULL));
        cap = sz + 16;
        buf = calloc(cap, 1);
        if (!buf) break;
        count(fSerializeFMUstate(c, in->st[0], ri(8) ? buf : NULL, ri(5) ? sz : (size_t)ri((int)cap)));
        if (sz && ri(3) == 0) buf[ri((int)sz)] ^= (fmi2Byte)(1 + ri(255));
        count(fDeSerializeFMUstate(c, buf, ri(5) ? sz : (size_t)ri((int)cap), ri(20) ? &st : NULL));
        if (st && ri(2)) count(fSetFMUstate(c, st));
        if (st) count(fFreeFMUstate(in->c, &st));
        free(buf);
        break;
    }
    case 24: case 25: {
        size_t m = rsize();
        fmi2ValueReference *vk = malloc((m ? m : 1) * sizeof *vk);
        fmi2Real *dv = malloc((m ? m : 1) * sizeof *dv), *out = malloc((n ? n : 1) * sizeof *out);
        for (k = 0; k < m; k++) { vk[k] = rvr(); dv[k] = rval(); }
        count(fGetDirectionalDerivative(c, ri(30) ? vr : NULL, n, ri(30) ? vk : NULL, m, ri(30) ? dv : NULL,
                                        ri(30) ? out : NULL));
        free(vk); free(dv); free(out);
        break;
    }
    case 26: {
        fmi2Integer *ord = malloc((n ? n : 1) * sizeof *ord);
        for (k = 0; k < n; k++) ord[k] = ri(4) - 1;
        count(ri(2) ? fSetRealInputDerivatives(c, vr, n, ord, rv) : fGetRealOutputDerivatives(c, vr, n, ord, rv));
        free(ord);
        break;
    }
    case 27: {
        fmi2Status sv; fmi2Real r; fmi2Integer iv; fmi2Boolean b; fmi2String s;
        int kind = ri(7) - 1;
        count(fCancelStep(c));
        count(fGetStatus(c, (fmi2StatusKind)kind, ri(5) ? &sv : NULL));
        count(fGetRealStatus(c, (fmi2StatusKind)kind, ri(5) ? &r : NULL));
        count(fGetIntegerStatus(c, (fmi2StatusKind)kind, ri(5) ? &iv : NULL));
        count(fGetBooleanStatus(c, (fmi2StatusKind)kind, ri(5) ? &b : NULL));
        count(fGetStringStatus(c, (fmi2StatusKind)kind, ri(5) ? &s : NULL));
        break;
    }
    case 28: {
        const char *cats[3] = {"logAll", "nonsense", NULL};
        count(fSetDebugLogging(c, (fmi2Boolean)ri(2), (size_t)ri(4), ri(10) ? cats : NULL));
        calls += 2;
        if (!fGetTypesPlatform() || !fGetVersion()) fprintf(stderr, "NULL platform or version\n");
        break;
    }
    /* model exchange */
    case 29: count(fEnterEventMode(c)); break;
    case 30: { fmi2EventInfo ei; count(fNewDiscreteStates(c, ri(10) ? &ei : NULL)); break; }
    case 31: count(fEnterContinuousTimeMode(c)); break;
    case 32: { fmi2Boolean a, b; count(fCompletedIntegratorStep(c, (fmi2Boolean)ri(2), ri(10) ? &a : NULL,
                                                                ri(10) ? &b : NULL)); break; }
    case 33: count(fSetTime(c, ri(5) ? ru() : rval())); break;
    case 34: {
        size_t nx = ri(3) ? 6 : rsize();
        fmi2Real *x = malloc((nx ? nx : 1) * sizeof *x);
        double base[6] = {0.0, 0.0, -0.55, 0.0, 0.0, 0.0};
        for (k = 0; k < nx; k++) x[k] = (k < 6 && ri(4)) ? base[k] + (ru() - 0.5) * 0.05 : rval();
        count(fSetContinuousStates(c, ri(30) ? x : NULL, nx));
        free(x);
        break;
    }
    case 35: case 36: {
        size_t nx = ri(3) ? 6 : rsize();
        fmi2Real *x = malloc((nx ? nx : 1) * sizeof *x);
        fmi2Real *p = ri(30) ? x : NULL;
        switch (ri(4)) {
        case 0: count(fGetDerivatives(c, p, nx)); break;
        case 1: count(fGetContinuousStates(c, p, nx)); break;
        case 2: count(fGetNominalsOfContinuousStates(c, p, nx)); break;
        default: count(fGetEventIndicators(c, p, ri(3) ? 0 : nx)); break;
        }
        free(x);
        break;
    }
    default: { /* the happy path of a co-simulation, so that long runs of steps happen */
        if (in->inited && in->type == fmi2CoSimulation) {
            fmi2ValueReference in_vr[5] = {1, 2, 3, 4, 5}, out_vr[12] = {10, 11, 12, 13, 20, 21, 22, 26, 27, 28, 30, 33};
            fmi2Real u[5], y[12];
            fmi2Status s;
            for (k = 0; k < 4; k++) u[k] = (ru() - 0.5) * 4.0;
            u[4] = ru() * 0.5;
            count(fSetReal(in->c, in_vr, 5, u));
            s = fDoStep(in->c, in->t, 1e-4, fmi2True);
            count(s);
            if (s == fmi2OK) { in->t += 1e-4; steps_ok++; }
            else if (ri(2)) { count(fReset(in->c)); in->inited = 0; in->t = 0.0; }
            count(fGetReal(in->c, out_vr, 12, y));
        } else if (in->type == fmi2CoSimulation || in->type == fmi2ModelExchange) {
            fmi2Status s;
            count(fSetupExperiment(in->c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
            count(fEnterInitializationMode(in->c));
            s = fExitInitializationMode(in->c);
            count(s);
            in->t = 0.0;
            if (s == fmi2OK) in->inited = 1;
        }
        break;
    }
    }
    free(vr);
    free(rv);
}

static long rss_kb(void)
{
    long pages = 0, resident = 0;
    FILE *f = fopen("/proc/self/statm", "r");
    if (f) {
        if (fscanf(f, "%ld %ld", &pages, &resident) != 2) resident = 0;
        fclose(f);
    }
    return resident * (sysconf(_SC_PAGESIZE) / 1024);
}

static fmi2Component ready_instance(void)
{
    fmi2ValueReference in_vr[4] = {1, 2, 3, 4};
    fmi2Real u[4] = {0.5, -0.5, 0.5, -0.5};
    fmi2Component c = fInstantiate("cycle", fmi2CoSimulation, GUID, RES, &CB, fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); exit(3); }
    if (fSetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning ||
        fEnterInitializationMode(c) > fmi2Warning || fExitInitializationMode(c) > fmi2Warning ||
        fSetReal(c, in_vr, 4, u) > fmi2Warning) {
        fprintf(stderr, "initialization failed\n");
        exit(3);
    }
    calls += 5;
    return c;
}

static void steps(fmi2Component c, int n)
{
    fmi2ValueReference out_vr[8] = {10, 11, 12, 13, 20, 21, 22, 30};
    fmi2Real y[8];
    int k;
    for (k = 0; k < n; k++) {
        if (fDoStep(c, k * 1e-4, 1e-4, fmi2True) != fmi2OK || fGetReal(c, out_vr, 8, y) != fmi2OK) {
            fprintf(stderr, "step %d failed\n", k);
            exit(3);
        }
        calls += 2;
    }
}

int main(int argc, char **argv)
{
    long n, i, rss0 = 0, rss_mid = 0, rss1;
    const char *mode;
    if (argc != 7) {
        fprintf(stderr, "usage: %s fuzz|cycles|many LIB.so GUID RESOURCE_URI N SEED\n", argv[0]);
        return 2;
    }
    mode = argv[1];
    load(argv[2]);
    GUID = argv[3];
    RES = argv[4];
    n = atol(argv[5]);
    rng_s ^= (uint64_t)atoll(argv[6]) * 0x9E3779B97F4A7C15ULL;
    if (!rng_s) rng_s = 1;
    if (!strcmp(mode, "fuzz")) {
        while (calls < n) one_call();
        for (i = 0; i < NI; i++) free_inst(&I[i]);
    } else if (!strcmp(mode, "cycles")) {
        for (i = 0; i < n; i++) {
            fmi2Component c = ready_instance();
            fmi2FMUstate st = NULL;
            steps(c, 10);
            if (fGetFMUstate(c, &st) != fmi2OK || fSetFMUstate(c, st) != fmi2OK || fFreeFMUstate(c, &st) != fmi2OK) {
                fprintf(stderr, "FMU state round trip failed\n");
                return 3;
            }
            fTerminate(c);
            fFreeInstance(c);
            calls += 5;
            if (i == 99) rss0 = rss_kb();          /* after the allocator has warmed up */
            if (i == n / 2) rss_mid = rss_kb();
        }
    } else if (!strcmp(mode, "many")) {
        fmi2Component *cs = calloc((size_t)n, sizeof *cs);
        rss0 = rss_kb();
        for (i = 0; i < n; i++) cs[i] = ready_instance();
        for (i = 0; i < n; i++) steps(cs[i], 1000);
        rss_mid = rss_kb();
        for (i = 0; i < n; i++) { fTerminate(cs[i]); fFreeInstance(cs[i]); calls += 2; }
        free(cs);
    } else {
        fprintf(stderr, "unknown mode %s\n", mode);
        return 2;
    }
    rss1 = rss_kb();
    printf("mode=%s\ncalls=%ld\nok=%ld\nwarning=%ld\ndiscard=%ld\nerror=%ld\nfatal=%ld\npending=%ld\n", mode, calls,
           by_status[0], by_status[1], by_status[2], by_status[3], by_status[4], by_status[5]);
    printf("steps_ok=%ld\n", steps_ok);
    printf("log_messages=%ld\nlog_bytes=%lu\nlive_allocs=%ld\nrss_start_kb=%ld\nrss_mid_kb=%ld\nrss_end_kb=%ld\n",
           n_log, (unsigned long)log_bytes, live_allocs, rss0, rss_mid, rss1);
    return live_allocs == 0 ? 0 : 4;
}
