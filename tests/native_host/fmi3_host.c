/* A minimal native FMI 3.0 co-simulation host: loads an FMU's shared library with dlopen and runs it
 * through the C API (fmi3InstantiateCoSimulation, fmi3EnterInitializationMode, fmi3SetFloat64,
 * fmi3ExitInitializationMode, fmi3DoStep, fmi3GetFloat64, fmi3Terminate, fmi3FreeInstance).
 * Used by tests/test_other_tools.py.
 *
 *   fmi3_host LIBRARY TOKEN RESOURCE_PATH STEPS STEP_SIZE [--set VR V1,V2,...]... [--input VR V1,V2,...]...
 *             [--get VR N]... [--probe]
 *
 * --set values are set in initialization mode, --input values before every step (an FMI 3.0
 * variable is set as a whole: all its values, comma-separated). --get VR N reads the N values of VR.
 * Prints one CSV line per communication point: the time, then the --get values.
 * With --probe it also makes calls a host must not make (fmi3DoStep before initialization,
 * fmi3ExitInitializationMode before fmi3EnterInitializationMode, fmi3EnterInitializationMode twice,
 * fmi3SetFloat64 after fmi3Terminate), prints "probe,<status>,..." and goes on; at the end it
 * frees the instance twice.
 * Exit code 0 on success, 1 on an FMI error (the FMU's log goes to stderr).
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3FunctionTypes.h"

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    fprintf(stderr, "[%d|%s] %s\n", (int)status, category ? category : "", message ? message : "");
}

#define LOAD(name)                                                              \
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);                         \
    if (!name) { fprintf(stderr, "missing symbol %s\n", #name); return 1; }

#define CHECK(call)                                                             \
    do {                                                                        \
        fmi3Status s_ = (call);                                                 \
        if (s_ > fmi3Warning) { fprintf(stderr, "%s returned %d\n", #call, (int)s_); return 1; } \
    } while (0)

#define MAX_VARS 64
#define MAX_VALUES 1024

typedef struct {
    fmi3ValueReference vr[MAX_VARS];
    size_t n_vr, n_values;
    fmi3Float64 values[MAX_VALUES];
} Values;

/* "V1,V2,..." for value reference vr, appended to v; 0 if it does not fit. */
static int add_values(Values *v, const char *vr, const char *list) {
    char *end;
    const char *p = list;
    if (v->n_vr >= MAX_VARS) return 0;
    v->vr[v->n_vr++] = (fmi3ValueReference)strtoul(vr, NULL, 10);
    for (;;) {
        if (v->n_values >= MAX_VALUES) return 0;
        v->values[v->n_values++] = strtod(p, &end);
        if (end == p) return 0;
        if (*end != ',') return *end == 0;
        p = end + 1;
    }
}

int main(int argc, char **argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: %s LIBRARY TOKEN RESOURCE_PATH STEPS STEP_SIZE [--set VR V1,...]... "
                "[--input VR V1,...]... [--get VR N]... [--probe]\n", argv[0]);
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
    LOAD(fmi3InstantiateCoSimulation) LOAD(fmi3EnterInitializationMode) LOAD(fmi3ExitInitializationMode)
    LOAD(fmi3SetFloat64) LOAD(fmi3GetFloat64) LOAD(fmi3DoStep) LOAD(fmi3Terminate) LOAD(fmi3FreeInstance)

    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    static Values start, input;
    fmi3ValueReference get_vr[MAX_VARS];
    size_t n_get = 0, n_get_values = 0;
    int probe = 0;
    for (int k = 6; k < argc; k++) {
        if (!strcmp(argv[k], "--probe")) { probe = 1; continue; }
        if ((!strcmp(argv[k], "--set") || !strcmp(argv[k], "--input")) && k + 2 < argc) {
            if (!add_values(argv[k][2] == 's' ? &start : &input, argv[k + 1], argv[k + 2])) {
                fprintf(stderr, "bad values %s\n", argv[k + 2]);
                return 2;
            }
            k += 2;
        } else if (!strcmp(argv[k], "--get") && k + 2 < argc && n_get < MAX_VARS) {
            get_vr[n_get++] = (fmi3ValueReference)strtoul(argv[k + 1], NULL, 10);
            n_get_values += strtoul(argv[k + 2], NULL, 10);
            k += 2;
        } else {
            fprintf(stderr, "bad argument %s\n", argv[k]);
            return 2;
        }
    }
    if (n_get_values > MAX_VALUES) { fprintf(stderr, "too many values to get\n"); return 2; }
    fmi3Float64 got[MAX_VALUES];
    fmi3Status probes[4] = {fmi3OK, fmi3OK, fmi3OK, fmi3OK};
    fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
    fmi3Float64 last = 0.0;

    fmi3Instance c = fmi3InstantiateCoSimulation("native", argv[2], argv[3], fmi3False, fmi3True, fmi3False,
                                                 fmi3False, NULL, 0, NULL, logger, NULL);
    if (!c) { fprintf(stderr, "fmi3InstantiateCoSimulation failed\n"); return 1; }
    if (probe) {
        probes[0] = fmi3DoStep(c, 0.0, h, fmi3True, &event, &terminate, &early, &last); /* before initialization */
        probes[1] = fmi3ExitInitializationMode(c);                                    /* before entering it */
    }
    CHECK(fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3True, steps * h));
    if (probe) probes[2] = fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3True, steps * h); /* twice */
    if (start.n_vr) CHECK(fmi3SetFloat64(c, start.vr, start.n_vr, start.values, start.n_values));
    CHECK(fmi3ExitInitializationMode(c));
    double t = 0.0;
    for (int k = 0; k <= steps; k++) {
        if (k > 0) {
            if (input.n_vr) CHECK(fmi3SetFloat64(c, input.vr, input.n_vr, input.values, input.n_values));
            CHECK(fmi3DoStep(c, t, h, fmi3True, &event, &terminate, &early, &last));
            t = k * h;
        }
        CHECK(fmi3GetFloat64(c, get_vr, n_get, got, n_get_values));
        printf("%.17g", t);
        for (size_t j = 0; j < n_get_values; j++) printf(",%.17g", got[j]);
        printf("\n");
    }
    CHECK(fmi3Terminate(c));
    if (probe) {
        probes[3] = input.n_vr ? fmi3SetFloat64(c, input.vr, input.n_vr, input.values, input.n_values) /* terminated */
                               : fmi3Error;
        printf("probe,%d,%d,%d,%d\n", (int)probes[0], (int)probes[1], (int)probes[2], (int)probes[3]);
    }
    fmi3FreeInstance(c);
    if (probe) fmi3FreeInstance(c); /* freed twice: must be ignored */
    return 0;
}
