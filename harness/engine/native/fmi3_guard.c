/* The binary of every flexarm FMI 3.0 FMU on Linux: a guard in front of pythonfmu3's export library.
 *
 * The FMU carries pythonfmu3's export library (as flexarm rebuilds it, harness/engine/fmi3_binary.py)
 * as binaries/<platform>/pythonfmu3-export.so beside this library, which is what a host loads as the
 * FMU's binary. It exports every fmi3 function and forwards a call to pythonfmu3 only once it has
 * been checked. What it adds:
 *
 * - Python for any host: pythonfmu3's library uses the Python C API of the host process without
 *   linking libpython. At fmi3InstantiateCoSimulation, in a process without Python, this library
 *   opens the libpython the FMU was built with (resources/flexarm_runtime.txt; the environment
 *   variable FLEXARM_PYTHON names another interpreter or libpython) with RTLD_GLOBAL, initializes
 *   it and adds the recorded site-packages (fmi_runtime.c, shared with the FMI 2.0 guard), and only
 *   then opens pythonfmu3's library. An instantiation that cannot load Python answers NULL, saying
 *   why through logMessage. It also checks the instantiationToken against the runtime file's and
 *   takes resourcePath as a plain path (or a file: URI).
 * - Co-simulation only, without event mode or clocks (the twins have neither): the model-exchange
 *   and scheduled-execution instantiations answer NULL, so does fmi3InstantiateCoSimulation with
 *   eventModeUsed; the functions of model exchange, event mode, clocks, configuration mode,
 *   derivatives and variable dependencies, and the get/set functions of types pythonfmu3 has no
 *   variables of, answer fmi3Error with a log line saying so.
 * - The FMI 3.0 co-simulation state machine (Instantiated, InitializationMode, StepMode,
 *   Terminated), with the error and fatal states of the FMI 2.0 guard: a call in the wrong state
 *   answers fmi3Error with a log line and never reaches pythonfmu3. Getters in InitializationMode,
 *   StepMode and Terminated; setters in Instantiated, InitializationMode and StepMode; fmi3DoStep
 *   and fmi3Terminate in StepMode; fmi3Reset (back to Instantiated), fmi3SetDebugLogging and the
 *   FMU state functions in every state. fmi3SetFMUState puts the instance in the state the FMU
 *   state was taken in (a serialized state carries it).
 *   A call that pythonfmu3 answers with fmi3Error changes the state as FMI 3.0 says (to the error
 *   state, where, as in Terminated, the getters, the FMU state functions, fmi3Reset and
 *   fmi3FreeInstance remain) when it is one that changes the mode (fmi3EnterInitializationMode,
 *   fmi3ExitInitializationMode, fmi3Terminate, fmi3Reset, fmi3DoStep); a refused get or set, or a
 *   refused FMU state (the slave then changed nothing) leaves the state as it was. fmi3Discard
 *   from fmi3DoStep (the slave kept its state) leaves the instance in StepMode.
 * - Arguments that would make pythonfmu3 dereference NULL, and a start time, stop time,
 *   tolerance, communication point or step that is not finite (a step must be > 0, and end at a
 *   finite time after its start), are refused with fmi3Error before the call reaches pythonfmu3;
 *   the state stays as it was.
 * - Text checked before Python sees it: the instantiation token, the resource path, log categories
 *   and String values must be UTF-8 (strict, as Python decodes it; a Latin-1 byte would reach
 *   pythonfmu3 as a NULL object and end the host); one that is not is refused with a log line
 *   quoting it with its other bytes written \xNN. The instance name may be any bytes: one that is
 *   not UTF-8 is used, and logged, written so.
 * - Handles that cannot crash the host: instances and FMU states are records of this library,
 *   looked up before use. A handle that is no live instance (freed, NULL, foreign or garbage)
 *   answers fmi3Error and never reaches pythonfmu3 (which would dereference it); fmi3FreeInstance
 *   of one is ignored. Handles are numbers this library hands out, never the same twice in a
 *   process: a freed handle never reaches a newer instance or state, even where pythonfmu3 reuses
 *   the memory. After fmi3Fatal an instance is unusable: every later call on it answers
 *   fmi3Error, except fmi3FreeInstance.
 * - FMU states: fmi3SetFMUState, fmi3FreeFMUState and the serialization functions answer fmi3Error
 *   for a state this library did not hand out, or freed, or of another FMU. fmi3GetFMUState and
 *   fmi3DeserializeFMUState given an existing state (*FMUState not NULL) replace it: the old one is
 *   freed, not leaked, and its handle is no longer valid. fmi3FreeFMUState sets *FMUState to NULL;
 *   with *FMUState NULL it does nothing. An instance's states are freed with it. Serialized states
 *   carry a header (format, instantiation token, the state machine's state, length, CRC-32): bytes
 *   of another FMU, or damaged ones, are refused before they reach Python.
 * - No invalid memory access at process exit: pythonfmu3 0.3.4, like pythonfmu 0.7.0, keeps its
 *   interpreter guard in a static std::shared_ptr that its __attribute__((destructor)) resets after
 *   the C++ static destructors have freed it (valgrind: invalid reads in finalizePythonInterpreter
 *   at exit). This library resets that pointer itself right after each instantiation, while it is
 *   alive; as Python is always initialized before (by the host or by this library), the guard owns
 *   no interpreter and resetting it finalizes nothing.
 *
 * The value checks (types, counts, finiteness, causality) are the slave's and the rebuilt library's
 * (harness/engine/fmi3_binary.py): a refused value answers fmi3Error and sets nothing.
 *
 * Most wrappers are generated from fmi3FunctionTypes.h (gen_fmi3_forward.py writes
 * fmi3_guard_forward.h, with each function's states); the functions that instantiate, free, step,
 * enter initialization, or hand out and read FMU states are below.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmi_runtime.h"

#define INNER_LIBRARY "pythonfmu3-export.so"
#define MAX_STATE_BYTES (1ull << 30) /* a serialized FMU state */
#define MAX_TEXT (1u << 16)          /* bytes of an instantiation token, resource path or log category */
#define MAX_STRING (1u << 16)        /* bytes per String value */
#define SHOWN 256                    /* bytes of a host's text quoted in a log line */

/* ------------------------------------------------------------------ the wrapped library */
static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;    /* registries, loading */
static pthread_mutex_t g_create = PTHREAD_MUTEX_INITIALIZER;  /* pythonfmu3's instantiation */
static void *g_inner;  /* its dlopen handle, once an instantiation has loaded it (never unloaded) */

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

/* The wrapped library's function ``name`` (cached in *slot); NULL if it has none or is not loaded. */
static void *inner_function(void **slot, const char *name) {
    void *f = __atomic_load_n(slot, __ATOMIC_ACQUIRE);
    if (f) return f;
    pthread_mutex_lock(&g_lock);
    if (g_inner) f = dlsym(g_inner, name);
    pthread_mutex_unlock(&g_lock);
    if (f) __atomic_store_n(slot, f, __ATOMIC_RELEASE);
    return f;
}

/* The wrapped library's function ``fmi3X`` as a fmi3XTYPE pointer. */
#define INNER(name) ((name##TYPE *)inner_function(&inner_##name, #name))
#define INNER_SLOT(name) static void *inner_##name;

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

/* ------------------------------------------------------------------ instances and states */
enum { ST_INSTANTIATED = 1, ST_INIT = 2, ST_STEP = 4, ST_TERMINATED = 8, ST_ERROR = 16, ST_DEAD = 32 };
#define ST_LIVE (ST_INSTANTIATED | ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)
#define GETTABLE (ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)
#define SETTABLE (ST_INSTANTIATED | ST_INIT | ST_STEP)
#define STATEFUL ST_LIVE /* the FMU state functions: FMI 3.0's super state "FMU State Setable" */

typedef struct Instance {
    struct Instance *next;
    fmi3Instance handle;              /* what the host holds */
    fmi3Instance inner;               /* pythonfmu3's instance */
    Model *model;
    int state;
    fmi3InstanceEnvironment env;      /* the host's logMessage and its environment */
    fmi3LogMessageCallback log;
    char last_error[512];             /* the last error pythonfmu3 logged */
    char reason[512];                 /* why the instance is in ST_ERROR / ST_DEAD */
} Instance;

typedef struct State {
    struct State *next;
    fmi3FMUState handle;              /* what the host holds */
    fmi3FMUState inner;               /* pythonfmu3's state */
    Instance *owner;                  /* freed with it (states of the same model are interchangeable) */
    Model *model;
    int fmi_state;                    /* the state machine's state it was taken in */
} State;

static Instance *g_instances;
static State *g_states;

static Instance *find_instance(fmi3Instance handle) {
    Instance *I;
    if (!handle) return NULL;
    pthread_mutex_lock(&g_lock);
    for (I = g_instances; I && I->handle != handle; I = I->next) {}
    pthread_mutex_unlock(&g_lock);
    return I;
}

static State *find_state(fmi3FMUState handle) {
    State *S;
    if (!handle) return NULL;
    pthread_mutex_lock(&g_lock);
    for (S = g_states; S && S->handle != handle; S = S->next) {}
    pthread_mutex_unlock(&g_lock);
    return S;
}

/* Handles are numbers, never addresses, and never the same twice in a process: the memory of a
 * freed instance or state is reused, its handle never is, so a freed handle never names a newer
 * instance or state. A tag tells instances and states apart; the values are no valid addresses
 * (not canonical on x86-64 and aarch64), so a host that dereferences one faults at once. */
#define INSTANCE_TAG 0xF1E3000000000000ull
#define STATE_TAG 0xF1E5000000000000ull
static uint64_t g_serial; /* under g_lock */

static void *new_handle(uint64_t tag) { return (void *)(uintptr_t)(tag | (++g_serial << 4)); }

/* Registers a new instance / state (gives it its handle). */
static void add_instance(Instance *I) {
    pthread_mutex_lock(&g_lock);
    I->handle = (fmi3Instance)new_handle(INSTANCE_TAG);
    I->next = g_instances;
    g_instances = I;
    pthread_mutex_unlock(&g_lock);
}

static void add_state(State *S) {
    pthread_mutex_lock(&g_lock);
    S->handle = (fmi3FMUState)new_handle(STATE_TAG);
    S->next = g_states;
    g_states = S;
    pthread_mutex_unlock(&g_lock);
}

static void forget_state(State *S) {
    pthread_mutex_lock(&g_lock);
    for (State **p = &g_states; *p; p = &(*p)->next)
        if (*p == S) { *p = S->next; break; }
    pthread_mutex_unlock(&g_lock);
}

/* ------------------------------------------------------------------ logging */
/* A message through a host's logMessage callback (the text is never a format). */
static void vlog_to(fmi3LogMessageCallback logMessage, fmi3InstanceEnvironment env, fmi3Status status,
                    const char *fmt, va_list ap) {
    char text[2048];
    if (!logMessage) return;
    vsnprintf(text, sizeof text, fmt, ap);
    logMessage(env, status, status >= fmi3Error ? "logStatusError" : "logStatusWarning", text);
}

static void log_to(fmi3LogMessageCallback logMessage, fmi3InstanceEnvironment env, fmi3Status status,
                   const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog_to(logMessage, env, status, fmt, ap);
    va_end(ap);
}

static void guard_log(Instance *I, fmi3Status status, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog_to(I->log, I->env, status, fmt, ap);
    va_end(ap);
}

/* The logMessage given to pythonfmu3 (its environment is the Instance): the host's, and the last
 * error kept for the reason of a later refusal. */
static void inner_log(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    Instance *I = (Instance *)env;
    if (!I) return;
    if (status >= fmi3Error) snprintf(I->last_error, sizeof I->last_error, "%s", message ? message : "");
    if (I->log) I->log(I->env, status, category, message);
}

static const char *state_name(int s) {
    switch (s) {
    case ST_INSTANTIATED: return "instantiated (before fmi3EnterInitializationMode)";
    case ST_INIT: return "initialization mode";
    case ST_STEP: return "step mode";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    default: return "unusable";
    }
}

static fmi3Status refuse_state(Instance *I, const char *fn) {
    if (I->state == ST_DEAD)
        guard_log(I, fmi3Error, "%s refused: the instance is unusable after fmi3Fatal (%s); free it", fn, I->reason);
    else if (I->state == ST_ERROR)
        guard_log(I, fmi3Error, "%s refused: the instance is in the error state after %s (the getters, "
                  "fmi3Reset, fmi3SetFMUState and fmi3FreeInstance remain)", fn, I->reason);
    else
        guard_log(I, fmi3Error, "%s is not allowed in %s", fn, state_name(I->state));
    return fmi3Error;
}

/* A refused argument: fmi3Error with a log line, nothing changed. */
static fmi3Status refuse(Instance *I, const char *fn, const char *why) {
    guard_log(I, fmi3Error, "%s refused: %s (nothing was done)", fn, why);
    return fmi3Error;
}

/* Whether one of the n strings is NULL (n > 0 and a NULL array is checked before). */
static int has_null(const fmi3String a[], size_t n) {
    for (size_t k = 0; a && k < n; k++)
        if (!a[k]) return 1;
    return 0;
}

/* Whether one of the n strings is not UTF-8 text of at most ``max`` bytes (NULL ones are checked
 * by has_null): Python decodes them strictly, and pythonfmu3 would hand it a NULL object. */
static int not_utf8(const fmi3String a[], size_t n, size_t max) {
    for (size_t k = 0; a && k < n; k++)
        if (a[k] && !flx_utf8_ok(a[k], max)) return 1;
    return 0;
}

/* Opens a function on instance ``instance`` allowed in the states ``mask``. */
#define BEGIN(fn, mask)                                    \
    Instance *I = find_instance(instance);                 \
    const char *fn_ = (fn);                                \
    if (!I) return fmi3Error;                              \
    if (!(I->state & (mask))) return refuse_state(I, fn_);

/* The status of a forwarded call: the state becomes ``on_ok`` after fmi3OK or fmi3Warning (0: as it
 * was), ``on_error`` after fmi3Error (0: as it was), unusable after fmi3Fatal (or no status). */
static fmi3Status finish(Instance *I, const char *fn, fmi3Status s, int on_ok, int on_error) {
    if (s == fmi3Fatal || s < fmi3OK || s > fmi3Fatal) {
        I->state = ST_DEAD;
        snprintf(I->reason, sizeof I->reason, "%s answered fmi3Fatal%s%s", fn, I->last_error[0] ? ": " : "",
                 I->last_error);
        return fmi3Fatal;
    }
    if (s == fmi3Error) {
        if (on_error) {
            I->state = on_error;
            snprintf(I->reason, sizeof I->reason, "%s answered fmi3Error%s%s", fn, I->last_error[0] ? ": " : "",
                     I->last_error);
        }
        return s;
    }
    if (s <= fmi3Warning && on_ok) I->state = on_ok;
    return s;
}

/* The generated wrappers: every fmi3 function not written below. */
#include "fmi3_guard_forward.h"

/* ------------------------------------------------------------------ version and instantiation */
INNER_SLOT(fmi3InstantiateCoSimulation)
INNER_SLOT(fmi3FreeInstance)
INNER_SLOT(fmi3EnterInitializationMode)
INNER_SLOT(fmi3DoStep)
INNER_SLOT(fmi3GetFMUState)
INNER_SLOT(fmi3SetFMUState)
INNER_SLOT(fmi3FreeFMUState)
INNER_SLOT(fmi3SerializedFMUStateSize)
INNER_SLOT(fmi3SerializeFMUState)
INNER_SLOT(fmi3DeserializeFMUState)
static void *inner_finalize;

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
    char err[2048] = "", *resources, *name, shown[SHOWN];
    int renamed;
    Instance *I;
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
    if (!flx_utf8_ok(instantiationToken, MAX_TEXT)) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: instantiationToken '%s' is not UTF-8 text", fn,
               flx_escape(instantiationToken, shown, sizeof shown));
        return NULL;
    }
    if (eventModeUsed) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: eventModeUsed must be fmi3False: this FMU has no "
               "event mode (hasEventMode is false)", fn);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0 && !requiredIntermediateVariables) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: requiredIntermediateVariables is NULL "
               "(nRequiredIntermediateVariables = %zu)", fn, nRequiredIntermediateVariables);
        return NULL;
    }
    if (resourcePath && !flx_utf8_ok(resourcePath, MAX_TEXT)) { /* (NULL: no local folder, below) */
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: resourcePath '%s' is not UTF-8 text", fn,
               flx_escape(resourcePath, shown, sizeof shown));
        return NULL;
    }
    if (!(resources = flx_resources_path(resourcePath, 1))) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: resourcePath '%s' is not a local folder (whose path "
               "is UTF-8 text)", fn, flx_escape(resourcePath, shown, sizeof shown));
        return NULL;
    }
    if (!(m = model_for(resources, err, sizeof err))) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: %s", fn, err);
        free(resources);
        return NULL;
    }
    if (m->token && strcmp(instantiationToken, m->token)) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: instantiationToken '%s' is not this FMU's (%s)", fn,
               flx_escape(instantiationToken, shown, sizeof shown), m->token);
        free(resources);
        return NULL;
    }
    /* Python in the process before pythonfmu3's library, whose Py* symbols it resolves */
    if (!flx_ensure_python(&m->python, err, sizeof err) || !load_inner(err, sizeof err) ||
        !(f = INNER(fmi3InstantiateCoSimulation))) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: %s", fn, err[0] ? err : "pythonfmu3's library has no "
               "fmi3InstantiateCoSimulation");
        free(resources);
        return NULL;
    }
    /* Any bytes make a name, but Python takes text: a name that is not UTF-8 is used, and logged,
     * with its other bytes written \xNN. */
    renamed = !flx_utf8_ok(instanceName, MAX_TEXT);
    if (!(I = calloc(1, sizeof *I)) || !(name = renamed ? flx_escape_dup(instanceName) : (char *)instanceName)) {
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s: out of memory", fn);
        free(I);
        free(resources);
        return NULL;
    }
    if (renamed)
        log_to(logMessage, instanceEnvironment, fmi3Warning, "%s: instanceName is not UTF-8 text; this instance is "
               "'%s' (the other bytes written \\xNN)", fn, name);
    I->model = m;
    I->env = instanceEnvironment;
    I->log = logMessage;
    finalize = (void (*)(void))inner_function(&inner_finalize, "finalizePythonInterpreter");
    pthread_mutex_lock(&g_create);
    /* early return and intermediate update: never used (the slave's step returns at its end) */
    I->inner = f(name, instantiationToken, resources, visible, loggingOn, fmi3False, earlyReturnAllowed,
                 requiredIntermediateVariables, nRequiredIntermediateVariables, I, inner_log, intermediateUpdate);
    /* pythonfmu3's interpreter guard: reset it now, while it is alive (see the top of this file) */
    if (finalize) finalize();
    pthread_mutex_unlock(&g_create);
    free(resources);
    if (renamed) free(name); /* pythonfmu3 keeps its own copy */
    if (!I->inner) {
        /* I stays allocated: pythonfmu3 was given it as its logging environment */
        log_to(logMessage, instanceEnvironment, fmi3Error, "%s failed: %s", fn,
               I->last_error[0] ? I->last_error : "(no message)");
        return NULL;
    }
    I->state = ST_INSTANTIATED;
    add_instance(I);
    return I->handle;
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

FMI3_Export void fmi3FreeInstance(fmi3Instance instance) {
    Instance *I = find_instance(instance);
    State *mine = NULL, *S, *next;
    fmi3FreeFMUStateTYPE *free_state = INNER(fmi3FreeFMUState);
    fmi3FreeInstanceTYPE *free_instance = INNER(fmi3FreeInstance);
    if (!I) return; /* freed, foreign or garbage (or NULL): ignored */
    pthread_mutex_lock(&g_lock);
    for (Instance **p = &g_instances; *p; p = &(*p)->next)
        if (*p == I) { *p = I->next; break; }
    for (State **q = &g_states; *q;) { /* its FMU states go with it */
        S = *q;
        if (S->owner == I) { *q = S->next; S->next = mine; mine = S; } else q = &S->next;
    }
    pthread_mutex_unlock(&g_lock);
    for (S = mine; S; S = next) {
        next = S->next;
        if (I->state != ST_DEAD && free_state) free_state(I->inner, &S->inner);
        free(S);
    }
    if (free_instance) free_instance(I->inner);
    free(I);
}

/* ------------------------------------------------------------------ initialization and stepping */
FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                                   fmi3Float64 tolerance, fmi3Float64 startTime,
                                                   fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    fmi3EnterInitializationModeTYPE *f = INNER(fmi3EnterInitializationMode);
    char why[256];
    BEGIN("fmi3EnterInitializationMode", ST_INSTANTIATED)
    if (!isfinite(startTime)) {
        snprintf(why, sizeof why, "startTime = %g is not finite", startTime);
        return refuse(I, fn_, why);
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        snprintf(why, sizeof why, "stopTime = %g must be finite and >= startTime = %g", stopTime, startTime);
        return refuse(I, fn_, why);
    }
    if (toleranceDefined && !(isfinite(tolerance) && tolerance > 0)) {
        snprintf(why, sizeof why, "tolerance = %g must be > 0 and finite", tolerance);
        return refuse(I, fn_, why);
    }
    if (!f) return fmi3Error;
    I->last_error[0] = 0;
    return finish(I, fn_, f(I->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime), ST_INIT,
                  ST_ERROR);
}

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                                  fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                  fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                                  fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    fmi3DoStepTYPE *f = INNER(fmi3DoStep);
    double t = currentCommunicationPoint, h = communicationStepSize;
    char why[256];
    BEGIN("fmi3DoStep", ST_STEP)
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return refuse(I, fn_, "an output argument (eventHandlingNeeded, terminateSimulation, earlyReturn, "
                      "lastSuccessfulTime) is NULL");
    if (!isfinite(t)) {
        snprintf(why, sizeof why, "currentCommunicationPoint = %g is not finite", t);
        return refuse(I, fn_, why);
    }
    if (!(isfinite(h) && h > 0)) {
        snprintf(why, sizeof why, "communicationStepSize = %g must be > 0 and finite", h);
        return refuse(I, fn_, why);
    }
    if (!isfinite(t + h) || !(t + h > t)) {
        snprintf(why, sizeof why, "the step's end, currentCommunicationPoint + communicationStepSize = %.17g + "
                 "%.17g s, is not a finite time after its start", t, h);
        return refuse(I, fn_, why);
    }
    if (!f) return fmi3Error;
    I->last_error[0] = 0;
    return finish(I, fn_, f(I->inner, t, h, noSetFMUStatePriorToCurrentPoint, eventHandlingNeeded, terminateSimulation,
                            earlyReturn, lastSuccessfulTime), 0, ST_ERROR);
}

/* ------------------------------------------------------------------ FMU states */
static const char STATE_MAGIC[8] = {'F', 'L', 'X', '3', 'S', 'T', 'A', '1'};
/* header: magic[8], token length u32, token, fmi state u32, payload length u64, crc u32; then the payload */

static const char *token_of(const Model *m) { return m->token ? m->token : ""; }

static size_t header_size(const Model *m) { return 8 + 4 + strlen(token_of(m)) + 4 + 8 + 4; }

/* The state handle ``handle`` of this instance's FMU; NULL (with a log line) if it is none. */
static State *state_of(Instance *I, const char *fn, fmi3FMUState handle) {
    State *S = find_state(handle);
    if (!S) { guard_log(I, fmi3Error, "%s: unknown FMU state %p (freed, or not from this FMU)", fn, handle); return NULL; }
    if (S->model != I->model) { guard_log(I, fmi3Error, "%s: the FMU state is from another FMU", fn); return NULL; }
    return S;
}

/* A new state (pythonfmu3's ``made``) taken in ``fmi_state``, replacing *FMUState if it is one. */
static fmi3Status hand_out(Instance *I, const char *fn, fmi3FMUState *FMUState, fmi3FMUState made, int fmi_state) {
    fmi3FreeFMUStateTYPE *free_state = INNER(fmi3FreeFMUState);
    State *S = calloc(1, sizeof *S), *old = *FMUState ? find_state(*FMUState) : NULL;
    if (!S) {
        if (free_state) free_state(I->inner, &made);
        guard_log(I, fmi3Error, "%s: out of memory", fn);
        return fmi3Error;
    }
    S->inner = made;
    S->owner = I;
    S->model = I->model;
    S->fmi_state = fmi_state;
    add_state(S);
    if (old) { /* replaced: freed, its handle no longer valid */
        forget_state(old);
        if (free_state) free_state(I->inner, &old->inner);
        free(old);
    }
    *FMUState = S->handle;
    return fmi3OK;
}

/* *FMUState on entry: NULL, or a state of this FMU (which the call replaces). */
static int state_argument_ok(Instance *I, const char *fn, fmi3FMUState *FMUState) {
    if (!FMUState) { guard_log(I, fmi3Error, "%s: FMUState is NULL", fn); return 0; }
    return !*FMUState || state_of(I, fn, *FMUState) != NULL;
}

FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    fmi3GetFMUStateTYPE *f = INNER(fmi3GetFMUState);
    fmi3FMUState made = NULL;
    fmi3Status s;
    BEGIN("fmi3GetFMUState", STATEFUL)
    if (!state_argument_ok(I, fn_, FMUState) || !f) return fmi3Error;
    s = finish(I, fn_, f(I->inner, &made), 0, 0);
    if (s > fmi3Warning || !made) return s > fmi3Warning ? s : fmi3Error;
    /* a state taken in the error state is restored as FMI 3.0 has it: terminated */
    return hand_out(I, fn_, FMUState, made, I->state == ST_ERROR ? ST_TERMINATED : I->state) == fmi3OK ? s : fmi3Error;
}

FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    fmi3SetFMUStateTYPE *f = INNER(fmi3SetFMUState);
    fmi3Status s;
    State *S;
    BEGIN("fmi3SetFMUState", STATEFUL)
    if (!(S = state_of(I, fn_, FMUState)) || !f) return fmi3Error;
    I->last_error[0] = 0;
    s = finish(I, fn_, f(I->inner, S->inner), 0, 0); /* refused: the slave changed nothing */
    if (s <= fmi3Warning) {
        I->state = S->fmi_state;
        I->reason[0] = 0;
    }
    return s;
}

FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    fmi3FreeFMUStateTYPE *f = INNER(fmi3FreeFMUState);
    fmi3Status s;
    State *S;
    BEGIN("fmi3FreeFMUState", STATEFUL)
    if (!FMUState) { guard_log(I, fmi3Error, "%s: FMUState is NULL", fn_); return fmi3Error; }
    if (!*FMUState) return fmi3OK; /* nothing to free */
    if (!(S = state_of(I, fn_, *FMUState)) || !f) return fmi3Error;
    s = finish(I, fn_, f(I->inner, &S->inner), 0, 0);
    if (s <= fmi3Warning) {
        forget_state(S);
        free(S);
        *FMUState = NULL;
    }
    return s;
}

/* pythonfmu3's serialized size of state S (its payload). */
static fmi3Status payload_size(Instance *I, const char *fn, State *S, size_t *n) {
    fmi3SerializedFMUStateSizeTYPE *f = INNER(fmi3SerializedFMUStateSize);
    fmi3Status s;
    if (!f) return fmi3Error;
    *n = 0;
    s = finish(I, fn, f(I->inner, S->inner, n), 0, 0);
    if (s <= fmi3Warning && *n > MAX_STATE_BYTES) {
        guard_log(I, fmi3Error, "%s: the state is too large (%zu bytes)", fn, *n);
        return fmi3Error;
    }
    return s;
}

FMI3_Export fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    fmi3Status s;
    size_t n;
    State *S;
    BEGIN("fmi3SerializedFMUStateSize", STATEFUL)
    if (!size) { guard_log(I, fmi3Error, "%s: size is NULL", fn_); return fmi3Error; }
    if (!(S = state_of(I, fn_, FMUState))) return fmi3Error;
    if ((s = payload_size(I, fn_, S, &n)) > fmi3Warning) return s;
    *size = header_size(I->model) + n;
    return s;
}

FMI3_Export fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                             size_t size) {
    fmi3SerializeFMUStateTYPE *f = INNER(fmi3SerializeFMUState);
    fmi3Status s;
    size_t n, h;
    unsigned char *o;
    uint32_t u;
    uint64_t len;
    State *S;
    BEGIN("fmi3SerializeFMUState", STATEFUL)
    if (!serializedState) { guard_log(I, fmi3Error, "%s: serializedState is NULL", fn_); return fmi3Error; }
    if (!(S = state_of(I, fn_, FMUState)) || !f) return fmi3Error;
    if ((s = payload_size(I, fn_, S, &n)) > fmi3Warning) return s;
    h = header_size(I->model);
    if (size != h + n) {
        guard_log(I, fmi3Error, "%s: size = %zu, but the state takes %zu bytes (fmi3SerializedFMUStateSize)", fn_,
                  size, h + n);
        return fmi3Error;
    }
    o = (unsigned char *)serializedState;
    s = finish(I, fn_, f(I->inner, S->inner, (fmi3Byte *)o + h, n), 0, 0);
    if (s > fmi3Warning) return s;
    memcpy(o, STATE_MAGIC, 8); o += 8;
    u = (uint32_t)strlen(token_of(I->model)); memcpy(o, &u, 4); o += 4;
    memcpy(o, token_of(I->model), u); o += u;
    u = (uint32_t)S->fmi_state; memcpy(o, &u, 4); o += 4;
    len = n; memcpy(o, &len, 8); o += 8;
    u = flx_crc32(o + 4, n); memcpy(o, &u, 4);
    return s;
}

FMI3_Export fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                               fmi3FMUState *FMUState) {
    fmi3DeserializeFMUStateTYPE *f = INNER(fmi3DeserializeFMUState);
    const unsigned char *p = (const unsigned char *)serializedState;
    const char *token;
    uint32_t tlen, fmi_state, crc;
    uint64_t len;
    fmi3FMUState made = NULL;
    fmi3Status s;
    BEGIN("fmi3DeserializeFMUState", STATEFUL)
    if (!state_argument_ok(I, fn_, FMUState) || !f) return fmi3Error;
    if (!serializedState || size < header_size(I->model) || memcmp(p, STATE_MAGIC, 8)) {
        guard_log(I, fmi3Error, "%s: the %zu bytes are not a serialized state of this FMU", fn_, size);
        return fmi3Error;
    }
    token = token_of(I->model);
    memcpy(&tlen, p + 8, 4);
    if (tlen != strlen(token) || memcmp(p + 12, token, tlen)) {
        guard_log(I, fmi3Error, "%s: the state is from another FMU (its instantiation token differs)", fn_);
        return fmi3Error;
    }
    p += 12 + tlen;
    memcpy(&fmi_state, p, 4); memcpy(&len, p + 4, 8); memcpy(&crc, p + 12, 4);
    p += 16;
    if (len != size - header_size(I->model) || len > MAX_STATE_BYTES || flx_crc32(p, (size_t)len) != crc ||
        !(fmi_state == ST_INSTANTIATED || fmi_state == ST_INIT || fmi_state == ST_STEP || fmi_state == ST_TERMINATED)) {
        guard_log(I, fmi3Error, "%s: the serialized state is damaged (length, checksum or header)", fn_);
        return fmi3Error;
    }
    s = finish(I, fn_, f(I->inner, (const fmi3Byte *)p, (size_t)len, &made), 0, 0);
    if (s > fmi3Warning || !made) return s > fmi3Warning ? s : fmi3Error;
    return hand_out(I, fn_, FMUState, made, (int)fmi_state) == fmi3OK ? s : fmi3Error;
}
