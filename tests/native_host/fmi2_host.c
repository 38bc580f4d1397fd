/* A minimal native FMI 2.0 co-simulation host: loads an FMU's shared library with dlopen and runs it
 * through the C API (fmi2Instantiate, fmi2SetupExperiment, initialization, fmi2SetReal, fmi2DoStep,
 * fmi2GetReal, fmi2Terminate, fmi2FreeInstance). Used by tests/test_other_tools.py.
 *
 *   fmi2_host LIBRARY GUID RESOURCE_URI STEPS STEP_SIZE [--set VR VALUE]... [--get VR]... [--probe]
 *
 * Prints one CSV line per communication point: the time, then the --get variables.
 * With --probe it first makes calls a host must not make (fmi2DoStep before initialization, an
 * unknown value reference, a NaN input, a fixed parameter after initialization), prints
 * "probe,<status>,..." and goes on; at the end it frees the instance twice.
 * Exit code 0 on success, 1 on an FMI error (the FMU's log goes to stderr).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    fprintf(stderr, "[%s|%d|%s] ", instance, (int)status, category ? category : "");
    va_list ap;
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

#define LOAD(name)                                                              \
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);                         \
    if (!name) { fprintf(stderr, "missing symbol %s\n", #name); return 1; }

#define CHECK(call)                                                             \
    do {                                                                        \
        fmi2Status s_ = (call);                                                 \
        if (s_ > fmi2Warning) { fprintf(stderr, "%s returned %d\n", #call, (int)s_); return 1; } \
    } while (0)

int main(int argc, char **argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: %s LIBRARY GUID RESOURCE_URI STEPS STEP_SIZE [--set VR VALUE]... [--get VR]...\n",
                argv[0]);
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2SetReal) LOAD(fmi2GetReal) LOAD(fmi2DoStep)
    LOAD(fmi2Terminate) LOAD(fmi2FreeInstance)
    fmi2Status probes[4] = {fmi2OK, fmi2OK, fmi2OK, fmi2OK};

    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    fmi2ValueReference set_vr[256], get_vr[256];
    fmi2Real set_val[256], get_val[256];
    size_t n_set = 0, n_get = 0;
    int probe = 0;
    for (int k = 6; k < argc; k++) {
        if (!strcmp(argv[k], "--probe")) { probe = 1; continue; }
        if (!strcmp(argv[k], "--set") && k + 2 < argc && n_set < 256) {
            set_vr[n_set] = (fmi2ValueReference)strtoul(argv[k + 1], NULL, 10);
            set_val[n_set++] = strtod(argv[k + 2], NULL);
            k += 2;
        } else if (!strcmp(argv[k], "--get") && k + 1 < argc && n_get < 256) {
            get_vr[n_get++] = (fmi2ValueReference)strtoul(argv[++k], NULL, 10);
        } else {
            fprintf(stderr, "bad argument %s\n", argv[k]);
            return 2;
        }
    }
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("native", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2True);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 1; }
    if (probe) probes[0] = fmi2DoStep(c, 0.0, h, fmi2True);  /* before initialization */
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, steps * h));
    CHECK(fmi2EnterInitializationMode(c));
    if (probe && n_set) {
        fmi2Real nan = 0.0 / 0.0;
        probes[1] = fmi2SetReal(c, set_vr, 1, &nan);          /* not finite */
    }
    if (n_set) CHECK(fmi2SetReal(c, set_vr, n_set, set_val));
    CHECK(fmi2ExitInitializationMode(c));
    if (probe && n_set) {
        fmi2ValueReference bad_vr = 999999;
        fmi2Real v = 0.0;
        probes[2] = fmi2GetReal(c, &bad_vr, 1, &v);           /* no such variable */
        probes[3] = fmi2SetReal(c, set_vr, 1, set_val);       /* a fixed parameter, after initialization */
        printf("probe,%d,%d,%d,%d\n", (int)probes[0], (int)probes[1], (int)probes[2], (int)probes[3]);
    }
    double t = 0.0;
    for (int k = 0; k <= steps; k++) {
        if (k > 0) {
            CHECK(fmi2DoStep(c, t, h, fmi2True));
            t = k * h;
        }
        CHECK(fmi2GetReal(c, get_vr, n_get, get_val));
        printf("%.17g", t);
        for (size_t j = 0; j < n_get; j++) printf(",%.17g", get_val[j]);
        printf("\n");
    }
    CHECK(fmi2Terminate(c));
    fmi2FreeInstance(c);
    if (probe) fmi2FreeInstance(c); /* freed twice: must be ignored */
    return 0;
}
