/* The binary of every flexarm FMI 3.0 FMU on Linux: a guard in front of pythonfmu3's export library.
 *
 * The FMU carries pythonfmu3's export library (as flexarm rebuilds it, harness/engine/fmi3_binary.py)
 * as binaries/<platform>/pythonfmu3-export.so beside this library, which is what a host loads as the
 * FMU's binary. It exports every fmi3 function and forwards each call unchanged, once the handles
 * in it have been checked:
 *
 * - Python for any host: pythonfmu3's library uses the Python C API of the host process without
 *   linking libpython. At fmi3InstantiateCoSimulation, in a process without Python, this library
 *   opens the libpython the FMU was built with (resources/flexarm_runtime.txt; the environment
 *   variable FLEXARM_PYTHON names another interpreter or libpython) with RTLD_GLOBAL, initializes
 *   it and adds the recorded site-packages (fmi_runtime.c, shared with the FMI 2.0 guard), and only
 *   then opens pythonfmu3's library. An instantiation that cannot load Python answers NULL, saying
 *   why through logMessage. It also checks the instantiationToken against the runtime file's and
 *   takes resourcePath as a plain path (or a file: URI). fmi3InstantiateModelExchange and
 *   fmi3InstantiateScheduledExecution answer NULL (co-simulation only).
 * - No invalid memory access at process exit: pythonfmu3 0.3.4, like pythonfmu 0.7.0, keeps its
 *   interpreter guard in a static std::shared_ptr that its __attribute__((destructor)) resets after
 *   the C++ static destructors have freed it (valgrind: invalid reads in finalizePythonInterpreter
 *   at exit). This library resets that pointer itself right after each instantiation, while it is
 *   alive; as Python is always initialized before (by the host or by this library), the guard owns
 *   no interpreter and resetting it finalizes nothing.
 * - Instances: every instance an fmi3Instantiate* function returns is kept in a registry. A call
 *   with a handle that is not a live instance (freed, NULL, foreign or garbage) answers fmi3Error
 *   and never reaches pythonfmu3 (which would dereference it); fmi3FreeInstance of one is ignored.
 * - The model-exchange functions (fmi3SetTime, fmi3GetContinuousStates, ...) answer fmi3Error on a
 *   co-simulation instance (pythonfmu3 would run them on it).
 * - After fmi3Fatal an instance is unusable: every later call on it answers fmi3Error, except
 *   fmi3FreeInstance.
 * - FMU states: every state fmi3GetFMUState or fmi3DeserializeFMUState hands out is kept in a
 *   registry until fmi3FreeFMUState. fmi3SetFMUState, fmi3FreeFMUState and the serialization
 *   functions answer fmi3Error for a state that is not in it (freed, of another FMU, garbage).
 *   fmi3GetFMUState and fmi3DeserializeFMUState given an existing state (*FMUState not NULL)
 *   replace it, as FMI 3.0 says: the old one is freed, not leaked. fmi3FreeFMUState sets
 *   *FMUState to NULL; with *FMUState NULL it does nothing.
 *
 * No state machine and no argument checks beyond the handles: what the rebuilt pythonfmu3 library
 * and the slave code refuse (fmi3DoStep before initialization, bad values, ...) they refuse themselves.
 *
 * The forwarding functions are generated from fmi3FunctionTypes.h (gen_fmi3_forward.py writes
 * fmi3_guard_forward.h); the functions that free instances or hand out states are below.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmi_runtime.h"

#define INNER_LIBRARY "pythonfmu3-export.so"

/* ------------------------------------------------------------------ the wrapped library */
static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_mutex_t g_create = PTHREAD_MUTEX_INITIALIZER;  /* pythonfmu3's instantiation */
static void *g_inner;          /* its dlopen handle, once an instantiation has loaded it */

/* Loads the wrapped library (Python must be in the process first). 0 with err if it cannot. */
static int load_inner(char *err, size_t errn) {
    char path[PATH_MAX + 32];
    int ok;
    pthread_mutex_lock(&g_lock);
    if (!g_inner) {
        if (!flx_beside_this_library(INNER_LIBRARY, path, sizeof path))
            snprintf(err, errn, "cannot locate this FMU's binary");
        else if (!(g_inner = dlopen(path, RTLD_NOW | RTLD_LOCAL)))
            snprintf(err, errn, "cannot load %s: %s", path, dlerror());
    }
    ok = g_inner != NULL;
    pthread_mutex_unlock(&g_lock);
    return ok;
}

/* The wrapped library's function ``name``; NULL if it has none (or is not loaded: no instance yet). */
static void *inner_function(const char *name) {
    void *f = NULL;
    pthread_mutex_lock(&g_lock);
    if (g_inner) f = dlsym(g_inner, name);
    pthread_mutex_unlock(&g_lock);
    return f;
}

/* ------------------------------------------------------------------ the runtime file */
/* What resources/flexarm_runtime.txt of one extracted FMU says: its instantiation token and the
 * Python it was built with. Kept until the library is unloaded. */
typedef struct Model {
    struct Model *next;
    char *resources;
    char *token;       /* NULL: the file has none (or there is no file) */
    FlxPython python;
} Model;

static Model *g_models;

/* The Model of the resources folder ``resources``; NULL with err (out of memory). A missing runtime
 * file is no error here: a Python host needs none (its interpreter is used), and a host without
 * Python is told what is missing by flx_ensure_python(). */
static Model *model_for(const char *resources, char *err, size_t errn) {
    char path[PATH_MAX + 64], *text, *line, *next, *f[4], ignored[256];
    Model *m;
    pthread_mutex_lock(&g_lock);
    for (m = g_models; m && strcmp(m->resources, resources); m = m->next) {}
    if (!m && (m = calloc(1, sizeof *m)) != NULL) {
        if (!(m->resources = flx_dup(resources))) {
            free(m);
            m = NULL;
        } else {
            snprintf(path, sizeof path, "%s/%s", resources, FLX_RUNTIME_FILE);
            if ((text = flx_read_text(path, ignored, sizeof ignored)) != NULL) {
                for (line = text; *line; line = next) {
                    int n;
                    if ((next = strchr(line, '\n'))) *next++ = 0; else next = line + strlen(line);
                    n = flx_fields(line, f, 4);
                    if (!flx_python_line(&m->python, f, n) && n == 2 && !strcmp(f[0], "guid")) {
                        free(m->token);
                        m->token = flx_dup(f[1]);
                    }
                }
                free(text);
            }
            m->next = g_models;
            g_models = m;
        }
    }
    pthread_mutex_unlock(&g_lock);
    if (!m) snprintf(err, errn, "out of memory");
    return m;
}

/* ------------------------------------------------------------------ logging */
/* A message through the host's logMessage callback (the text is never a format). */
static void log_to(fmi3LogMessageCallback logMessage, fmi3InstanceEnvironment env, fmi3Status status,
                   const char *fmt, ...) {
    char text[2048];
    va_list ap;
    if (!logMessage) return;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    logMessage(env, status, status >= fmi3Error ? "logStatusError" : "logStatusWarning", text);
}

/* ------------------------------------------------------------------ registries */
typedef struct {
    void **items;
    size_t n, cap;
} Registry;

static Registry g_instances, g_cosim, g_dead, g_states;  /* g_cosim: the co-simulation instances;
                                                          * g_dead: instances that answered fmi3Fatal */

static long reg_find(const Registry *r, const void *p) {
    for (size_t i = 0; i < r->n; i++)
        if (r->items[i] == p) return (long)i;
    return -1;
}

static int reg_has(Registry *r, const void *p) {
    int found;
    if (!p) return 0;
    pthread_mutex_lock(&g_lock);
    found = reg_find(r, p) >= 0;
    pthread_mutex_unlock(&g_lock);
    return found;
}

/* Locked by the caller. 0 if out of memory. */
static int reg_add_locked(Registry *r, void *p) {
    if (reg_find(r, p) >= 0) return 1;
    if (r->n == r->cap) {
        size_t cap = r->cap ? 2 * r->cap : 16;
        void **items = realloc(r->items, cap * sizeof *items);
        if (!items) return 0;
        r->items = items;
        r->cap = cap;
    }
    r->items[r->n++] = p;
    return 1;
}

static void reg_remove_locked(Registry *r, const void *p) {
    long i = reg_find(r, p);
    if (i >= 0) r->items[i] = r->items[--r->n];
}

static int reg_add(Registry *r, void *p) {
    int ok;
    pthread_mutex_lock(&g_lock);
    ok = reg_add_locked(r, p);
    pthread_mutex_unlock(&g_lock);
    return ok;
}

/* Removes p; 1 if it was there. */
static int reg_take(Registry *r, const void *p) {
    long i;
    if (!p) return 0;
    pthread_mutex_lock(&g_lock);
    i = reg_find(r, p);
    if (i >= 0) r->items[i] = r->items[--r->n];
    pthread_mutex_unlock(&g_lock);
    return i >= 0;
}

static void register_instance(fmi3Instance instance, int cosimulation) {
    pthread_mutex_lock(&g_lock);
    reg_remove_locked(&g_dead, instance);  /* a new instance at the address of a freed one */
    reg_remove_locked(&g_cosim, instance);
    if (!reg_add_locked(&g_instances, instance) || (cosimulation && !reg_add_locked(&g_cosim, instance))) {
        reg_remove_locked(&g_instances, instance);
        /* out of memory: the instance could never be used through this guard */
        fmi3FreeInstanceTYPE *free_it = g_inner ? (fmi3FreeInstanceTYPE *)dlsym(g_inner, "fmi3FreeInstance") : NULL;
        pthread_mutex_unlock(&g_lock);
        if (free_it) free_it(instance);
        return;
    }
    pthread_mutex_unlock(&g_lock);
}

/* A live instance that has not answered fmi3Fatal. */
static int usable(fmi3Instance instance) {
    int ok;
    if (!instance) return 0;
    pthread_mutex_lock(&g_lock);
    ok = reg_find(&g_instances, instance) >= 0 && reg_find(&g_dead, instance) < 0;
    pthread_mutex_unlock(&g_lock);
    return ok;
}

static int is_cosimulation(fmi3Instance instance) {
    return reg_has(&g_cosim, instance);
}

/* The status of a forwarded call; fmi3Fatal makes the instance unusable. */
static fmi3Status after(fmi3Instance instance, fmi3Status status) {
    if (status == fmi3Fatal) reg_add(&g_dead, instance);
    else if (status < fmi3OK || status > fmi3Fatal) { reg_add(&g_dead, instance); return fmi3Fatal; }
    return status;
}

#include "fmi3_guard_forward.h"

/* ------------------------------------------------------------------ version and instantiation */
FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                                     fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                                     fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                                     const fmi3ValueReference requiredIntermediateVariables[],
                                                     size_t nRequiredIntermediateVariables,
                                                     fmi3InstanceEnvironment instanceEnvironment,
                                                     fmi3LogMessageCallback logMessage,
                                                     fmi3IntermediateUpdateCallback intermediateUpdate) {
    fmi3InstantiateCoSimulationTYPE *f;
    void (*finalize)(void);
    char err[2048] = "", *resources;
    fmi3Instance made;
    Model *m;
    const char *fn = "fmi3InstantiateCoSimulation";
    if (!instanceName || !*instanceName) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: instanceName is empty", fn);
        return NULL;
    }
    if (!instantiationToken) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: instantiationToken is NULL", fn);
        return NULL;
    }
    if (!(resources = flx_resources_path(resourcePath, 1))) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: resourcePath '%s' is not a local folder", fn,
               resourcePath ? resourcePath : "(NULL)");
        return NULL;
    }
    if (!(m = model_for(resources, err, sizeof err))) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: %s", fn, err);
        free(resources);
        return NULL;
    }
    if (m->token && strcmp(instantiationToken, m->token)) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: instantiationToken '%s' is not this FMU's (%s)", fn,
               instantiationToken, m->token);
        free(resources);
        return NULL;
    }
    /* Python in the process before pythonfmu3's library, whose Py* symbols it resolves */
    if (!flx_ensure_python(&m->python, err, sizeof err) || !load_inner(err, sizeof err)) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: %s", fn, err);
        free(resources);
        return NULL;
    }
    f = (fmi3InstantiateCoSimulationTYPE *)inner_function(fn);
    finalize = (void (*)(void))inner_function("finalizePythonInterpreter");
    pthread_mutex_lock(&g_create);
    made = f ? f(instanceName, instantiationToken, resources, visible, loggingOn, eventModeUsed, earlyReturnAllowed,
                 requiredIntermediateVariables, nRequiredIntermediateVariables, instanceEnvironment, logMessage,
                 intermediateUpdate)
             : NULL;
    /* pythonfmu3's interpreter guard: reset it now, while it is alive (see the top of this file) */
    if (finalize) finalize();
    pthread_mutex_unlock(&g_create);
    free(resources);
    if (made) register_instance(made, 1);
    return made;
}

FMI3_Export fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                                      fmi3InstanceEnvironment instanceEnvironment,
                                                      fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    log_to(logMessage, instanceEnvironment, fmi3Error,
           "fmi3InstantiateModelExchange: this FMU supports co-simulation only (fmi3InstantiateCoSimulation)");
    return NULL;
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                                           fmi3String resourcePath, fmi3Boolean visible,
                                                           fmi3Boolean loggingOn,
                                                           fmi3InstanceEnvironment instanceEnvironment,
                                                           fmi3LogMessageCallback logMessage,
                                                           fmi3ClockUpdateCallback clockUpdate,
                                                           fmi3LockPreemptionCallback lockPreemption,
                                                           fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    log_to(logMessage, instanceEnvironment, fmi3Error,
           "fmi3InstantiateScheduledExecution: this FMU supports co-simulation only (fmi3InstantiateCoSimulation)");
    return NULL;
}

/* ------------------------------------------------------------------ instances */
FMI3_Export void fmi3FreeInstance(fmi3Instance instance) {
    fmi3FreeInstanceTYPE *f = (fmi3FreeInstanceTYPE *)inner_function("fmi3FreeInstance");
    if (!reg_take(&g_instances, instance)) return;  /* freed, foreign or garbage: ignored */
    reg_take(&g_dead, instance);
    reg_take(&g_cosim, instance);
    if (f) f(instance);
}

/* ------------------------------------------------------------------ FMU states */
static fmi3Status free_state(fmi3Instance instance, fmi3FMUState state) {
    fmi3FreeFMUStateTYPE *f = (fmi3FreeFMUStateTYPE *)inner_function("fmi3FreeFMUState");
    fmi3FMUState s = state;
    fmi3Status status;
    if (!f) return fmi3Error;
    status = after(instance, f(instance, &s));
    if (status <= fmi3Warning) reg_take(&g_states, state);
    return status;
}

/* A state made by fmi3GetFMUState or fmi3DeserializeFMUState: registered, replacing *FMUState. */
static fmi3Status hand_out(fmi3Instance instance, fmi3FMUState *FMUState, fmi3FMUState made, fmi3Status status) {
    if (status > fmi3Warning || !made) return status > fmi3Warning ? status : fmi3Error;
    if (!reg_add(&g_states, made)) {
        free_state(instance, made);
        return fmi3Error;
    }
    if (*FMUState && *FMUState != made) free_state(instance, *FMUState);  /* replaced */
    *FMUState = made;
    return status;
}

/* *FMUState on entry: NULL, or a state this guard handed out. */
static int state_argument_ok(fmi3FMUState *FMUState) {
    return FMUState && (!*FMUState || reg_has(&g_states, *FMUState));
}

FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    fmi3GetFMUStateTYPE *f = (fmi3GetFMUStateTYPE *)inner_function("fmi3GetFMUState");
    fmi3FMUState made = NULL;
    fmi3Status status;
    if (!usable(instance) || !f || !state_argument_ok(FMUState)) return fmi3Error;
    status = after(instance, f(instance, &made));
    return hand_out(instance, FMUState, made, status);
}

FMI3_Export fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                               fmi3FMUState *FMUState) {
    fmi3DeserializeFMUStateTYPE *f = (fmi3DeserializeFMUStateTYPE *)inner_function("fmi3DeserializeFMUState");
    fmi3FMUState made = NULL;
    fmi3Status status;
    if (!usable(instance) || !f || !state_argument_ok(FMUState)) return fmi3Error;
    status = after(instance, f(instance, serializedState, size, &made));
    return hand_out(instance, FMUState, made, status);
}

FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    fmi3Status status;
    if (!usable(instance) || !FMUState) return fmi3Error;
    if (!*FMUState) return fmi3OK;  /* nothing to free */
    if (!reg_has(&g_states, *FMUState)) return fmi3Error;
    status = free_state(instance, *FMUState);
    if (status <= fmi3Warning) *FMUState = NULL;
    return status;
}

FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    fmi3SetFMUStateTYPE *f = (fmi3SetFMUStateTYPE *)inner_function("fmi3SetFMUState");
    if (!usable(instance) || !f || !reg_has(&g_states, FMUState)) return fmi3Error;
    return after(instance, f(instance, FMUState));
}

FMI3_Export fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    fmi3SerializedFMUStateSizeTYPE *f = (fmi3SerializedFMUStateSizeTYPE *)inner_function("fmi3SerializedFMUStateSize");
    if (!usable(instance) || !f || !size || !reg_has(&g_states, FMUState)) return fmi3Error;
    return after(instance, f(instance, FMUState, size));
}

FMI3_Export fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                             size_t size) {
    fmi3SerializeFMUStateTYPE *f = (fmi3SerializeFMUStateTYPE *)inner_function("fmi3SerializeFMUState");
    if (!usable(instance) || !f || (!serializedState && size) || !reg_has(&g_states, FMUState)) return fmi3Error;
    return after(instance, f(instance, FMUState, serializedState, size));
}
