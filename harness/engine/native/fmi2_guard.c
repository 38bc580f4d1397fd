/* The binary of every flexarm FMU on Linux: a guard in front of pythonfmu's FMI 2.0 runtime.
 *
 * A flexarm FMU runs Python (the slave classes of fmu_src.slaves) through pythonfmu's export
 * library, which the FMU carries as binaries/linux64/pythonfmu-export.so. This library is
 * what a host loads as the FMU's binary; it exports the fmi2 functions and forwards each call
 * to pythonfmu once the call has been checked. What it adds:
 *
 * - Python for any host. pythonfmu's library uses the Python C API of the host process, so a
 *   host without Python symbols (OpenModelica, Dymola, Simulink, a plain C program) could not
 *   load it. If the process has no Python, this library opens the libpython the FMU was built
 *   with (resources/flexarm_runtime.txt; the environment variable FLEXARM_PYTHON names another
 *   interpreter or libpython) with RTLD_GLOBAL, initializes it without signal handlers, adds
 *   the recorded site-packages, and releases the GIL. The interpreter is never finalized. (This
 *   part, with reading the runtime file's Python and other utilities, is in fmi_runtime.c, which
 *   the FMI 3.0 guard shares.)
 * - The FMI 2.0 state machine, with the state masks of the Modelica Reference-FMUs: a call in
 *   the wrong state returns fmi2Error with a log line and changes nothing.
 * - Arguments checked against the model description (resources/flexarm_runtime.txt): value
 *   references and their types, causality and variability (a fixed parameter cannot be set
 *   after initialization, an output never), NULL arrays, non-finite Real values, steps and times
 *   that are not finite and positive, a step whose end is not a finite time after its start, a
 *   communication point that is not the FMU's time. A refused call returns fmi2Error and changes
 *   nothing.
 * - Text checked before Python sees it: every string a host passes (the GUID, the resource
 *   location, log categories, String values) must be UTF-8 (strict, as Python decodes it; a
 *   Latin-1 byte would reach pythonfmu as a NULL object and end the host); one that is not is
 *   refused with a log line quoting it with its other bytes written \xNN. The instance name may
 *   be any bytes: one that is not UTF-8 is used, and logged, written so.
 * - Statuses that say what happened: pythonfmu returns fmi2OK from calls whose Python side
 *   logged an error (a refused parameter at fmi2ExitInitializationMode); here a call whose
 *   Python side logged an error returns fmi2Error (fmi2Discard for fmi2DoStep, whose state is
 *   then unchanged). No Real value is returned with fmi2OK unless it is finite.
 * - Handles that cannot crash the host: instances and FMU states are kept in registries and
 *   every handle is looked up before use, so a freed, foreign or garbage handle gets fmi2Error
 *   (fmi2FreeInstance of one is ignored). After fmi2Fatal from pythonfmu (whose instance then
 *   holds freed Python objects), every later call answers fmi2Error and the instance is never
 *   passed to pythonfmu again.
 * - Serialized FMU states carry a header (format, GUID, length, CRC-32), so bytes from another
 *   FMU or garbage are refused before they reach Python.
 * - pythonfmu's log messages reach the host with every '%' doubled: pythonfmu passes its text as
 *   the format, so a '%' in a message would make a formatting host read arguments that are not there.
 * - No memory growth per instance: pythonfmu's fmi2Instantiate leaks about 4 kB (its loader runs
 *   the slave module again, defining a new class it never frees, and puts the resources folder on
 *   sys.path once more). A freed instance is reset (fmi2Reset: a new Python slave, as a new
 *   instance has) and kept, up to POOL_MAX per FMU, for the next fmi2Instantiate.
 * - No crash at process exit: pythonfmu 0.7.0 keeps its interpreter guard in a static
 *   std::shared_ptr that its __attribute__((destructor)) resets after the C++ static destructors
 *   have already freed it (valgrind: invalid read in finalizePythonInterpreter); the decrement
 *   in the freed block corrupts the heap ("corrupted double-linked list" at exit). This library
 *   resets that pointer itself right after each instantiation, while it is alive, so the
 *   exit-time reset finds it empty.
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

#include "fmi2Functions.h"
#include "fmi_runtime.h"

#define INNER_LIBRARY "pythonfmu-export.so"
#define MAX_NVR (1u << 20)           /* values per get/set call */
#define MAX_STRING (1u << 16)         /* bytes per String value */
#define MAX_TEXT (1u << 16)           /* bytes of a GUID, resource location or log category */
#define SHOWN 256                     /* bytes of a host's text quoted in a log line */
#define MAX_STATE_BYTES (1ull << 30)  /* a serialized FMU state */
#define MIN_STEP 1e-12                /* s; and 1e-12 relative to the time */
#define POOL_MAX 4                    /* freed pythonfmu instances kept per FMU for reuse */

/* ------------------------------------------------------------------ pythonfmu's functions */
typedef struct {
    void *handle;
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2GetIntegerTYPE *GetInteger;
    fmi2GetBooleanTYPE *GetBoolean;
    fmi2GetStringTYPE *GetString;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2SetStringTYPE *SetString;
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
    fmi2DoStepTYPE *DoStep;
    void (*finalize_python)(void);
} Inner;

static Inner inner;
static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;       /* registries, loading */
static pthread_mutex_t g_create = PTHREAD_MUTEX_INITIALIZER;     /* pythonfmu's instantiate */

/* ------------------------------------------------------------------ the model description */
typedef struct {
    char type;         /* 'R', 'I', 'B', 'S'; 0: no such value reference */
    char causality;    /* 'p' parameter, 'c' calculatedParameter, 'i' input, 'o' output, 'l' local, 'x' independent */
    char variability;  /* 'c' constant, 'f' fixed, 't' tunable, 'd' discrete, 'n' continuous */
    char *name;
} Var;

struct Instance;

/* A pythonfmu instance and the callbacks it logs through (env = the slot). */
typedef struct Slot {
    struct Slot *next;            /* in its model's pool while free */
    fmi2Component inner;
    fmi2CallbackFunctions cb;
    struct Instance *user;        /* the instance using it; NULL while pooled */
    fmi2Status worst;             /* worst status logged while pooled (its reset) */
} Slot;

typedef struct Model {
    struct Model *next;
    Slot *pool;
    size_t n_pool;
    char *resources;    /* decoded path of the resources folder */
    char *guid;
    size_t n_vars;      /* value references are 0 .. n_vars - 1 (pythonfmu numbers them so) */
    Var *vars;
    FlxPython python;   /* the Python the FMU was built with */
} Model;

static Model *g_models;

/* ------------------------------------------------------------------ instances and states */
enum { ST_INSTANTIATED = 1, ST_INIT = 2, ST_STEP = 4, ST_TERMINATED = 8, ST_ERROR = 16, ST_DEAD = 32 };
#define ST_LIVE (ST_INSTANTIATED | ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)

typedef struct Instance {
    struct Instance *next;
    Model *model;
    Slot *slot;
    fmi2Component inner;          /* slot->inner */
    int state;
    char *name;
    fmi2CallbackFunctions host;   /* the host's callbacks (a copy: the host's struct may go) */
    int logging_on;
    char **categories;
    size_t n_categories;
    fmi2Status worst;             /* worst status pythonfmu logged during the current call */
    double time;                  /* the FMU's time, once initialized */
    int time_known;
    double start_time;
    char reason[1024];            /* why the instance is in ST_ERROR / ST_DEAD */
} Instance;

typedef struct State {
    struct State *next;
    Instance *owner;              /* the instance that made it (states of the same model are interchangeable) */
    Model *model;
    fmi2FMUstate inner;
    int fmi_state;
    double time;
    int time_known;
} State;

static Instance *g_instances;
static State *g_states;

static Instance *find_instance(fmi2Component c) {
    Instance *I;
    if (!c) return NULL;
    pthread_mutex_lock(&g_lock);
    for (I = g_instances; I && I != (Instance *)c; I = I->next) {}
    pthread_mutex_unlock(&g_lock);
    return I;
}

static State *find_state(fmi2FMUstate s) {
    State *S;
    if (!s) return NULL;
    pthread_mutex_lock(&g_lock);
    for (S = g_states; S && S != (State *)s; S = S->next) {}
    pthread_mutex_unlock(&g_lock);
    return S;
}

static void forget_state(State *S) {
    State **p;
    pthread_mutex_lock(&g_lock);
    for (p = &g_states; *p; p = &(*p)->next) {
        if (*p == S) { *p = S->next; break; }
    }
    pthread_mutex_unlock(&g_lock);
}

/* ------------------------------------------------------------------ logging */
static const char *category_of(fmi2Status s) {
    switch (s) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void emit(Instance *I, fmi2Status status, const char *category, const char *text) {
    size_t k, o = 0;
    int wanted;
    char escaped[4096];
    if (!I->host.logger) return;
    /* warnings and worse always; the rest only with debug logging on (and its categories) */
    wanted = status >= fmi2Warning;
    if (!wanted && I->logging_on) {
        wanted = I->n_categories == 0;
        for (k = 0; k < I->n_categories && !wanted; k++)
            wanted = category && (!strcmp(category, I->categories[k]) || !strcmp("logAll", I->categories[k]));
    }
    if (!wanted) return;
    /* The message is a format for hosts that format it (FMI 2.0) and the text itself for hosts
     * that do not (fmpy's ctypes logger takes no arguments): a '%' in the text is written '%%'. */
    for (k = 0; text[k] && o + 2 < sizeof escaped; k++) {
        if (text[k] == '%') escaped[o++] = '%';
        escaped[o++] = text[k];
    }
    escaped[o] = 0;
    I->host.logger(I->host.componentEnvironment, I->name, status, category ? category : category_of(status),
                   escaped);
}

/* The logger given to pythonfmu: its messages are text, never a format. */
static void inner_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                         fmi2String category, fmi2String message, ...) {
    Slot *sl = (Slot *)env;
    Instance *I = sl ? sl->user : NULL;
    const char *text = message ? message : "";
    (void)instance;
    if (status > fmi2Fatal) status = fmi2Error;
    if (!I) {
        if (sl && status > sl->worst) sl->worst = status;
        return;
    }
    if (status > I->worst) I->worst = status;
    if (status >= fmi2Error) snprintf(I->reason, sizeof I->reason, "%s", text);
    emit(I, status, category, text);
}

static void guard_log(Instance *I, fmi2Status status, const char *fmt, ...) {
    char text[sizeof I->reason];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    if (status >= fmi2Error && I->state != ST_DEAD && I->state != ST_ERROR)
        snprintf(I->reason, sizeof I->reason, "%s", text);
    emit(I, status, category_of(status), text);
}

/* Before an instance exists: log through the host's callbacks directly. */
static void early_log(const fmi2CallbackFunctions *f, const char *name, const char *fmt, ...) {
    char text[2048];
    va_list ap;
    if (!f || !f->logger) return;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    for (char *p = text; *p; p++)
        if (*p == '%') *p = ' '; /* the text is passed as the format (see emit) */
    f->logger(f->componentEnvironment, name ? name : "?", fmi2Error, "logStatusError", text);
}

static const char *state_name(int s) {
    switch (s) {
    case ST_INSTANTIATED: return "instantiated (before fmi2EnterInitializationMode)";
    case ST_INIT: return "initialization mode";
    case ST_STEP: return "step mode";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    default: return "unusable";
    }
}

static fmi2Status refuse_state(Instance *I, const char *fn) {
    if (I->state == ST_DEAD)
        guard_log(I, fmi2Error, "%s refused: the instance is unusable after a fatal error (%s); free it", fn,
                  I->reason);
    else if (I->state == ST_ERROR)
        guard_log(I, fmi2Error, "%s refused: the instance is in the error state after: %s "
                  "(fmi2Reset, fmi2SetFMUstate or fmi2FreeInstance)", fn, I->reason);
    else
        guard_log(I, fmi2Error, "%s is not allowed in %s", fn, state_name(I->state));
    return fmi2Error;
}

#define BEGIN(fn, mask)                                    \
    Instance *I = find_instance(c);                        \
    const char *fn_ = (fn);                                \
    if (!I) return fmi2Error;                              \
    if (!(I->state & (mask))) return refuse_state(I, fn_);

/* The status of a forwarded call: what pythonfmu returned, made worse by what its Python side
 * logged. ``state_on_error``: the state an error leaves (0: unchanged). */
static fmi2Status finish(Instance *I, const char *fn, fmi2Status s, int state_on_error) {
    if (s == fmi2Fatal || I->worst == fmi2Fatal || s < fmi2OK || s > fmi2Pending) {
        I->state = ST_DEAD;
        if (!I->reason[0]) snprintf(I->reason, sizeof I->reason, "%s returned fatal", fn);
        return fmi2Fatal;
    }
    if (s == fmi2Pending) s = fmi2Error; /* never asynchronous */
    if (s == fmi2Error || I->worst >= fmi2Error) {
        if (state_on_error) I->state = state_on_error;
        return fmi2Error;
    }
    return s;
}

/* ------------------------------------------------------------------ the runtime file */
static void free_model(Model *m) {
    size_t k;
    if (!m) return;
    for (k = 0; k < m->n_vars; k++) free(m->vars[k].name);
    flx_python_free(&m->python);
    free(m->vars); free(m->resources); free(m->guid);
    free(m);
}

static Model *read_model(const char *resources, char *err, size_t errn) {
    char path[PATH_MAX + 64], *text, *line, *next, *f[8];
    Model *m = calloc(1, sizeof *m);
    size_t cap_vars = 0;
    if (!m) { snprintf(err, errn, "out of memory"); return NULL; }
    snprintf(path, sizeof path, "%s/%s", resources, FLX_RUNTIME_FILE);
    if (!(text = flx_read_text(path, err, errn))) goto fail;
    m->resources = flx_dup(resources);
    for (line = text; line && *line; line = next) {
        int n;
        next = strchr(line, '\n');
        if (next) *next++ = 0;
        n = flx_fields(line, f, 8);
        if (flx_python_line(&m->python, f, n)) continue; /* the Python the FMU was built with */
        if (n == 2 && !strcmp(f[0], "guid")) {
            free(m->guid);
            m->guid = flx_dup(f[1]);
        } else if (n == 6 && !strcmp(f[0], "var")) {
            char *end;
            unsigned long vr = strtoul(f[1], &end, 10);
            if (*end || vr >= 10000000ul) { snprintf(err, errn, "%s: bad value reference %s", path, f[1]); goto fail; }
            if (vr >= cap_vars) {
                size_t old = cap_vars;
                cap_vars = vr + 1 > 2 * cap_vars ? vr + 1 : 2 * cap_vars;
                m->vars = realloc(m->vars, cap_vars * sizeof *m->vars);
                memset(m->vars + old, 0, (cap_vars - old) * sizeof *m->vars);
            }
            if (vr + 1 > m->n_vars) m->n_vars = vr + 1;
            m->vars[vr].type = f[2][0];
            m->vars[vr].causality = !strcmp(f[3], "calculatedParameter") ? 'c' : !strcmp(f[3], "independent") ? 'x'
                                    : f[3][0];
            m->vars[vr].variability = !strcmp(f[4], "continuous") ? 'n' : f[4][0];
            free(m->vars[vr].name);
            m->vars[vr].name = flx_dup(f[5]);
        }
    }
    free(text);
    if (!m->guid) { snprintf(err, errn, "%s has no guid", path); text = NULL; goto fail; }
    return m;
fail:
    free(text);
    free_model(m);
    return NULL;
}

static Model *model_for(const char *resources, char *err, size_t errn) {
    Model *m;
    pthread_mutex_lock(&g_lock);
    for (m = g_models; m && strcmp(m->resources, resources); m = m->next) {}
    if (!m && (m = read_model(resources, err, errn)) != NULL) {
        m->next = g_models;
        g_models = m;
    }
    pthread_mutex_unlock(&g_lock);
    return m;
}

static int load_inner(char *err, size_t errn) {
    char path[PATH_MAX + 32];
    void *h;
    int ok = 0;
    pthread_mutex_lock(&g_lock);
    if (inner.handle) { pthread_mutex_unlock(&g_lock); return 1; }
    if (!flx_beside_this_library(INNER_LIBRARY, path, sizeof path)) {
        snprintf(err, errn, "cannot locate this FMU's binary");
        goto done;
    }
    h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) { snprintf(err, errn, "cannot load %s: %s", path, dlerror()); goto done; }
#define SYM(field, name)                                                            \
    if (!(*(void **)&inner.field = dlsym(h, name))) {                               \
        snprintf(err, errn, "%s has no %s", path, name);                            \
        goto done;                                                                  \
    }
    SYM(Instantiate, "fmi2Instantiate") SYM(FreeInstance, "fmi2FreeInstance")
    SYM(SetupExperiment, "fmi2SetupExperiment") SYM(EnterInitializationMode, "fmi2EnterInitializationMode")
    SYM(ExitInitializationMode, "fmi2ExitInitializationMode") SYM(Terminate, "fmi2Terminate")
    SYM(Reset, "fmi2Reset") SYM(GetReal, "fmi2GetReal") SYM(GetInteger, "fmi2GetInteger")
    SYM(GetBoolean, "fmi2GetBoolean") SYM(GetString, "fmi2GetString") SYM(SetReal, "fmi2SetReal")
    SYM(SetInteger, "fmi2SetInteger") SYM(SetBoolean, "fmi2SetBoolean") SYM(SetString, "fmi2SetString")
    SYM(GetFMUstate, "fmi2GetFMUstate") SYM(SetFMUstate, "fmi2SetFMUstate") SYM(FreeFMUstate, "fmi2FreeFMUstate")
    SYM(SerializedFMUstateSize, "fmi2SerializedFMUstateSize") SYM(SerializeFMUstate, "fmi2SerializeFMUstate")
    SYM(DeSerializeFMUstate, "fmi2DeSerializeFMUstate") SYM(DoStep, "fmi2DoStep")
#undef SYM
    *(void **)&inner.finalize_python = dlsym(h, "finalizePythonInterpreter"); /* optional */
    inner.handle = h;
    ok = 1;
done:
    pthread_mutex_unlock(&g_lock);
    return ok;
}

/* ------------------------------------------------------------------ argument checks */
static const char *causality_name(char c) {
    switch (c) {
    case 'p': return "parameter"; case 'c': return "calculated parameter"; case 'i': return "input";
    case 'o': return "output"; case 'x': return "the independent variable"; default: return "local variable";
    }
}

static const char *type_name(char t) {
    return t == 'R' ? "Real" : t == 'I' ? "Integer" : t == 'B' ? "Boolean" : "String";
}

/* ``vr`` and ``value`` of a get/set call: sizes, NULLs, value references and types. */
static int check_refs(Instance *I, const char *fn, const fmi2ValueReference vr[], size_t nvr, const void *value,
                      char type) {
    size_t i;
    if (nvr == 0) return 1;
    if (!vr || !value) { guard_log(I, fmi2Error, "%s: vr or value is NULL (nvr = %zu)", fn, nvr); return 0; }
    if (nvr > MAX_NVR) { guard_log(I, fmi2Error, "%s: nvr = %zu is more than %u", fn, nvr, MAX_NVR); return 0; }
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= I->model->n_vars || I->model->vars[vr[i]].type == 0) {
            guard_log(I, fmi2Error, "%s: value reference %u is not a variable of this FMU", fn, vr[i]);
            return 0;
        }
        if (I->model->vars[vr[i]].type != type) {
            guard_log(I, fmi2Error, "%s: value reference %u (%s) is a %s, not a %s", fn, vr[i],
                      I->model->vars[vr[i]].name, type_name(I->model->vars[vr[i]].type), type_name(type));
            return 0;
        }
    }
    return 1;
}

/* May ``vr`` be set now? Parameters and inputs; fixed ones only before initialization ends. */
static int check_settable(Instance *I, const char *fn, fmi2ValueReference vr) {
    const Var *v = &I->model->vars[vr];
    if (v->causality != 'p' && v->causality != 'i') {
        guard_log(I, fmi2Error, "%s: %s is %s %s: it cannot be set", fn, v->name,
                  v->causality == 'i' || v->causality == 'o' ? "an" : "a", causality_name(v->causality));
        return 0;
    }
    if (v->variability == 'c') {
        guard_log(I, fmi2Error, "%s: %s is a constant: it cannot be set", fn, v->name);
        return 0;
    }
    if (v->variability == 'f' && !(I->state & (ST_INSTANTIATED | ST_INIT))) {
        guard_log(I, fmi2Error, "%s: %s is a fixed parameter: it can be set only before "
                  "fmi2ExitInitializationMode (nothing was set)", fn, v->name);
        return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------ FMI: common functions */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    char err[2048] = "", shown[SHOWN];
    char *resources, *name;
    int renamed;
    Model *m;
    Instance *I;
    if (!functions) return NULL;
    if (!instanceName || !*instanceName) { early_log(functions, "?", "fmi2Instantiate: instanceName is empty"); return NULL; }
    /* Any bytes make a name (FMI 2.0 says nothing of its encoding), but Python takes text: a name
     * that is not UTF-8 is used, and logged, with its other bytes written \xNN. */
    renamed = !flx_utf8_ok(instanceName, MAX_TEXT);
    name = renamed ? flx_escape_dup(instanceName) : (char *)instanceName;
    if (!name) return NULL;
#define FAIL(...) do { early_log(functions, name, __VA_ARGS__); if (renamed) free(name); return NULL; } while (0)
    if (fmuType != fmi2CoSimulation)
        FAIL("fmi2Instantiate: this FMU supports co-simulation only (fmuType = %d)", (int)fmuType);
    if (!fmuGUID) FAIL("fmi2Instantiate: fmuGUID is NULL");
    if (!flx_utf8_ok(fmuGUID, MAX_TEXT))
        FAIL("fmi2Instantiate: fmuGUID '%s' is not UTF-8 text", flx_escape(fmuGUID, shown, sizeof shown));
    if (!fmuResourceLocation) FAIL("fmi2Instantiate: fmuResourceLocation is NULL");
    if (!flx_utf8_ok(fmuResourceLocation, MAX_TEXT))
        FAIL("fmi2Instantiate: fmuResourceLocation '%s' is not UTF-8 text",
             flx_escape(fmuResourceLocation, shown, sizeof shown));
    resources = flx_resources_path(fmuResourceLocation, 0);
    if (!resources)
        FAIL("fmi2Instantiate: fmuResourceLocation '%s' is not a local folder (whose path is UTF-8 text)",
             flx_escape(fmuResourceLocation, shown, sizeof shown));
    m = model_for(resources, err, sizeof err);
    if (!m) { free(resources); FAIL("fmi2Instantiate: %s", err); }
    if (strcmp(fmuGUID, m->guid)) {
        free(resources);
        FAIL("fmi2Instantiate: GUID '%s' is not this FMU's (%s)", flx_escape(fmuGUID, shown, sizeof shown), m->guid);
    }
    if (!flx_ensure_python(&m->python, err, sizeof err) || !load_inner(err, sizeof err)) {
        free(resources);
        FAIL("fmi2Instantiate: %s", err);
    }
#undef FAIL
    I = calloc(1, sizeof *I);
    if (!I || !(I->name = renamed ? name : flx_dup(instanceName))) {
        free(I); free(resources); if (renamed) free(name);
        return NULL;
    }
    I->model = m;
    I->host = *functions;
    I->logging_on = loggingOn != fmi2False;
    if (renamed)
        guard_log(I, fmi2Warning, "fmi2Instantiate: instanceName is not UTF-8 text; this instance is '%s' "
                  "(the other bytes written \\xNN)", I->name);
    pthread_mutex_lock(&g_lock);
    if ((I->slot = m->pool) != NULL) { /* a freed instance, already reset */
        m->pool = I->slot->next;
        m->n_pool--;
    }
    pthread_mutex_unlock(&g_lock);
    if (I->slot) {
        I->slot->next = NULL;
        I->slot->user = I;
    } else {
        Slot *sl = calloc(1, sizeof *sl);
        if (!sl) { free(I->name); free(I); free(resources); return NULL; }
        sl->cb.logger = inner_logger;
        sl->cb.allocateMemory = calloc;
        sl->cb.freeMemory = free;
        sl->cb.componentEnvironment = sl;
        sl->user = I;
        I->slot = sl;
        pthread_mutex_lock(&g_create);
        sl->inner = inner.Instantiate(I->name, fmuType, m->guid, resources, &sl->cb, visible, fmi2True);
        /* pythonfmu's interpreter guard: reset it now, while it is alive (see the top of this file) */
        if (inner.finalize_python) inner.finalize_python();
        pthread_mutex_unlock(&g_create);
        if (!sl->inner || I->worst >= fmi2Error) {
            if (sl->inner && I->worst < fmi2Fatal) inner.FreeInstance(sl->inner);
            early_log(functions, I->name, "fmi2Instantiate failed: %s",
                      I->reason[0] ? I->reason : "(no message)");
            if (!sl->inner || I->worst < fmi2Fatal) free(sl); /* else pythonfmu may still log through it */
            free(I->name);
            free(I);
            free(resources);
            return NULL;
        }
    }
    free(resources);
    I->inner = I->slot->inner;
    I->state = ST_INSTANTIATED;
    pthread_mutex_lock(&g_lock);
    I->next = g_instances;
    g_instances = I;
    pthread_mutex_unlock(&g_lock);
    return I;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *I = find_instance(c), **p;
    State *S, *next;
    size_t k;
    if (!I) return; /* unknown or already freed: nothing to do */
    pthread_mutex_lock(&g_lock);
    for (p = &g_instances; *p; p = &(*p)->next)
        if (*p == I) { *p = I->next; break; }
    /* its FMU states go with it (FMI 2.0: fmi2FreeInstance frees all the instance's memory) */
    State *mine = NULL;
    for (State **q = &g_states; *q;) {
        S = *q;
        if (S->owner == I) { *q = S->next; S->next = mine; mine = S; } else q = &S->next;
    }
    pthread_mutex_unlock(&g_lock);
    for (S = mine; S; S = next) {
        next = S->next;
        if (I->state != ST_DEAD) inner.FreeFMUstate(I->inner, &S->inner);
        free(S);
    }
    if (I->state != ST_DEAD) {
        /* reset and keep it for the next fmi2Instantiate, or free it if the pool is full */
        Slot *sl = I->slot;
        int keep;
        fmi2Status s = fmi2OK;
        sl->user = NULL;
        sl->worst = fmi2OK;
        pthread_mutex_lock(&g_lock);
        keep = I->model->n_pool < POOL_MAX;
        pthread_mutex_unlock(&g_lock);
        if (keep) s = inner.Reset(sl->inner);
        if (keep && s <= fmi2Warning && sl->worst < fmi2Error) {
            pthread_mutex_lock(&g_lock);
            sl->next = I->model->pool;
            I->model->pool = sl;
            I->model->n_pool++;
            pthread_mutex_unlock(&g_lock);
        } else if (s != fmi2Fatal && sl->worst != fmi2Fatal) {
            inner.FreeInstance(sl->inner);
            free(sl);
        } /* else: after fatal, pythonfmu's instance holds freed objects: it is never touched again */
    }
    for (k = 0; k < I->n_categories; k++) free(I->categories[k]);
    free(I->categories);
    free(I->name);
    free(I);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    size_t k;
    BEGIN("fmi2SetDebugLogging", ST_LIVE)
    if (nCategories > 0 && !categories) {
        guard_log(I, fmi2Error, "%s: categories is NULL (nCategories = %zu)", fn_, nCategories);
        return fmi2Error;
    }
    if (nCategories > 1024) {
        guard_log(I, fmi2Error, "%s: nCategories = %zu is too many", fn_, nCategories);
        return fmi2Error;
    }
    for (k = 0; k < nCategories; k++) {
        char shown[SHOWN];
        if (!categories[k]) { guard_log(I, fmi2Error, "%s: category %zu is NULL", fn_, k); return fmi2Error; }
        if (!flx_utf8_ok(categories[k], MAX_TEXT)) {
            guard_log(I, fmi2Error, "%s: category %zu, '%s', is not UTF-8 text (nothing was changed)", fn_, k,
                      flx_escape(categories[k], shown, sizeof shown));
            return fmi2Error;
        }
    }
    for (k = 0; k < I->n_categories; k++) free(I->categories[k]);
    free(I->categories);
    I->categories = nCategories ? calloc(nCategories, sizeof *I->categories) : NULL;
    I->n_categories = I->categories ? nCategories : 0;
    for (k = 0; k < I->n_categories; k++) I->categories[k] = flx_dup(categories[k]);
    I->logging_on = loggingOn != fmi2False;
    return fmi2OK; /* pythonfmu keeps logging everything to us; the filter is here */
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    fmi2Status s;
    BEGIN("fmi2SetupExperiment", ST_INSTANTIATED)
    if (!isfinite(startTime)) {
        guard_log(I, fmi2Error, "%s: startTime = %g is not finite", fn_, startTime);
        return fmi2Error;
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        guard_log(I, fmi2Error, "%s: stopTime = %g must be finite and >= startTime = %g", fn_, stopTime, startTime);
        return fmi2Error;
    }
    if (toleranceDefined && !(isfinite(tolerance) && tolerance > 0)) {
        guard_log(I, fmi2Error, "%s: tolerance = %g must be > 0 and finite", fn_, tolerance);
        return fmi2Error;
    }
    I->worst = fmi2OK;
    s = inner.SetupExperiment(I->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
    s = finish(I, fn_, s, ST_ERROR);
    if (s <= fmi2Warning) I->start_time = startTime;
    return s;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    fmi2Status s;
    BEGIN("fmi2EnterInitializationMode", ST_INSTANTIATED)
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.EnterInitializationMode(I->inner), ST_ERROR);
    if (s <= fmi2Warning) I->state = ST_INIT;
    return s;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    fmi2Status s;
    BEGIN("fmi2ExitInitializationMode", ST_INIT)
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.ExitInitializationMode(I->inner), ST_ERROR);
    if (s <= fmi2Warning) {
        I->state = ST_STEP;
        I->time = I->start_time;
        I->time_known = 1;
    }
    return s;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    fmi2Status s;
    BEGIN("fmi2Terminate", ST_STEP)
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.Terminate(I->inner), ST_ERROR);
    if (s <= fmi2Warning) I->state = ST_TERMINATED;
    return s;
}

fmi2Status fmi2Reset(fmi2Component c) {
    fmi2Status s;
    BEGIN("fmi2Reset", ST_LIVE)
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.Reset(I->inner), ST_ERROR);
    if (s <= fmi2Warning) {
        I->state = ST_INSTANTIATED;
        I->time_known = 0;
        I->start_time = 0.0;
        I->reason[0] = 0;
    }
    return s;
}

/* ------------------------------------------------------------------ getting and setting values */
#define GETTABLE (ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)
#define SETTABLE (ST_INSTANTIATED | ST_INIT | ST_STEP)

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    fmi2Status s;
    size_t i;
    BEGIN("fmi2GetReal", GETTABLE)
    if (!check_refs(I, fn_, vr, nvr, value, 'R')) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.GetReal(I->inner, vr, nvr, value), 0);
    if (s > fmi2Warning) return s;
    for (i = 0; i < nvr; i++) {
        if (!isfinite(value[i])) {
            guard_log(I, fmi2Error, "%s: %s is not finite (%g)", fn_, I->model->vars[vr[i]].name, value[i]);
            return fmi2Error;
        }
    }
    return s;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    BEGIN("fmi2GetInteger", GETTABLE)
    if (!check_refs(I, fn_, vr, nvr, value, 'I')) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    I->worst = fmi2OK;
    return finish(I, fn_, inner.GetInteger(I->inner, vr, nvr, value), 0);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    BEGIN("fmi2GetBoolean", GETTABLE)
    if (!check_refs(I, fn_, vr, nvr, value, 'B')) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    I->worst = fmi2OK;
    return finish(I, fn_, inner.GetBoolean(I->inner, vr, nvr, value), 0);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    BEGIN("fmi2GetString", GETTABLE)
    if (!check_refs(I, fn_, vr, nvr, value, 'S')) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    I->worst = fmi2OK;
    return finish(I, fn_, inner.GetString(I->inner, vr, nvr, value), 0);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    BEGIN("fmi2SetReal", SETTABLE)
    if (!check_refs(I, fn_, vr, nvr, value, 'R')) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (!check_settable(I, fn_, vr[i])) return fmi2Error;
        if (!isfinite(value[i])) {
            guard_log(I, fmi2Error, "%s: %s = %g is not finite (nothing was set)", fn_,
                      I->model->vars[vr[i]].name, value[i]);
            return fmi2Error;
        }
    }
    if (nvr == 0) return fmi2OK;
    I->worst = fmi2OK;
    return finish(I, fn_, inner.SetReal(I->inner, vr, nvr, value), ST_ERROR);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    size_t i;
    BEGIN("fmi2SetInteger", SETTABLE)
    if (!check_refs(I, fn_, vr, nvr, value, 'I')) return fmi2Error;
    for (i = 0; i < nvr; i++)
        if (!check_settable(I, fn_, vr[i])) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    I->worst = fmi2OK;
    return finish(I, fn_, inner.SetInteger(I->inner, vr, nvr, value), ST_ERROR);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    size_t i;
    fmi2Boolean *v;
    fmi2Status s;
    BEGIN("fmi2SetBoolean", SETTABLE)
    if (!check_refs(I, fn_, vr, nvr, value, 'B')) return fmi2Error;
    for (i = 0; i < nvr; i++)
        if (!check_settable(I, fn_, vr[i])) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    v = malloc(nvr * sizeof *v);
    if (!v) { guard_log(I, fmi2Error, "%s: out of memory", fn_); return fmi2Error; }
    for (i = 0; i < nvr; i++) v[i] = value[i] ? fmi2True : fmi2False;
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.SetBoolean(I->inner, vr, nvr, v), ST_ERROR);
    free(v);
    return s;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    size_t i;
    BEGIN("fmi2SetString", SETTABLE)
    if (!check_refs(I, fn_, vr, nvr, value, 'S')) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (!check_settable(I, fn_, vr[i])) return fmi2Error;
        if (!value[i]) {
            guard_log(I, fmi2Error, "%s: the value of %s is NULL", fn_, I->model->vars[vr[i]].name);
            return fmi2Error;
        }
        if (!flx_utf8_ok(value[i], MAX_STRING)) {
            guard_log(I, fmi2Error, "%s: the value of %s is not UTF-8 text of at most %u bytes", fn_,
                      I->model->vars[vr[i]].name, MAX_STRING);
            return fmi2Error;
        }
    }
    if (nvr == 0) return fmi2OK;
    I->worst = fmi2OK;
    return finish(I, fn_, inner.SetString(I->inner, vr, nvr, value), ST_ERROR);
}

/* ------------------------------------------------------------------ FMU states */
#define STATEFUL (ST_INSTANTIATED | ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)
static const char STATE_MAGIC[8] = {'F', 'L', 'X', 'S', 'T', 'A', 'T', '1'};
/* header: magic[8], guid length u32, guid, fmi state u32, time known u32, time f64, payload length u64, crc u32 */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    fmi2FMUstate got = NULL;
    fmi2Status s;
    State *S;
    BEGIN("fmi2GetFMUstate", STATEFUL)
    if (!FMUstate) { guard_log(I, fmi2Error, "%s: FMUstate is NULL", fn_); return fmi2Error; }
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.GetFMUstate(I->inner, &got), 0);
    if (s > fmi2Warning) return s;
    S = find_state(*FMUstate);
    if (S && S->model == I->model) {
        inner.FreeFMUstate(I->inner, &S->inner); /* update the given state in place */
    } else {
        S = calloc(1, sizeof *S); /* a NULL or unknown handle: a new state */
        if (!S) { inner.FreeFMUstate(I->inner, &got); guard_log(I, fmi2Error, "%s: out of memory", fn_); return fmi2Error; }
        pthread_mutex_lock(&g_lock);
        S->next = g_states;
        g_states = S;
        pthread_mutex_unlock(&g_lock);
    }
    S->owner = I;
    S->model = I->model;
    S->inner = got;
    S->fmi_state = I->state == ST_ERROR ? ST_STEP : I->state;
    S->time = I->time;
    S->time_known = I->time_known;
    *FMUstate = S;
    return s;
}

static State *state_of(Instance *I, const char *fn, fmi2FMUstate FMUstate) {
    State *S = find_state(FMUstate);
    if (!S) { guard_log(I, fmi2Error, "%s: unknown FMU state %p (freed, or not from this FMU)", fn, FMUstate); return NULL; }
    if (S->model != I->model) { guard_log(I, fmi2Error, "%s: the FMU state is from another FMU", fn); return NULL; }
    return S;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    fmi2Status s;
    State *S;
    BEGIN("fmi2SetFMUstate", STATEFUL)
    if (!(S = state_of(I, fn_, FMUstate))) return fmi2Error;
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.SetFMUstate(I->inner, S->inner), ST_ERROR);
    if (s <= fmi2Warning) {
        I->state = S->fmi_state;
        I->time = S->time;
        I->time_known = S->time_known;
        I->reason[0] = 0;
    }
    return s;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    State *S;
    BEGIN("fmi2FreeFMUstate", STATEFUL | ST_DEAD)
    if (!FMUstate) { guard_log(I, fmi2Error, "%s: FMUstate is NULL", fn_); return fmi2Error; }
    if (!*FMUstate) return fmi2OK;
    if (!(S = state_of(I, fn_, *FMUstate))) return fmi2Error;
    forget_state(S);
    if (I->state != ST_DEAD) inner.FreeFMUstate(I->inner, &S->inner);
    free(S);
    *FMUstate = NULL;
    return fmi2OK;
}

/* The payload (pythonfmu's bytes) of a state, in a new buffer. */
static unsigned char *payload_of(Instance *I, const char *fn, State *S, size_t *n) {
    size_t size = 0;
    unsigned char *buf;
    fmi2Status s;
    I->worst = fmi2OK;
    s = finish(I, fn, inner.SerializedFMUstateSize(I->inner, S->inner, &size), 0);
    if (s > fmi2Warning) return NULL;
    if (size > MAX_STATE_BYTES || !(buf = malloc(size ? size : 1))) {
        guard_log(I, fmi2Error, "%s: the state is too large (%zu bytes)", fn, size);
        return NULL;
    }
    I->worst = fmi2OK;
    s = finish(I, fn, inner.SerializeFMUstate(I->inner, S->inner, (fmi2Byte *)buf, size), 0);
    if (s > fmi2Warning) { free(buf); return NULL; }
    *n = size;
    return buf;
}

static size_t header_size(const Model *m) { return 8 + 4 + strlen(m->guid) + 4 + 4 + 8 + 8 + 4; }

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    State *S;
    size_t n = 0;
    unsigned char *payload;
    BEGIN("fmi2SerializedFMUstateSize", STATEFUL)
    if (!size) { guard_log(I, fmi2Error, "%s: size is NULL", fn_); return fmi2Error; }
    if (!(S = state_of(I, fn_, FMUstate))) return fmi2Error;
    if (!(payload = payload_of(I, fn_, S, &n))) return fmi2Error;
    free(payload);
    *size = header_size(I->model) + n;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    State *S;
    size_t n = 0, h;
    unsigned char *payload, *o;
    uint32_t u;
    uint64_t len;
    BEGIN("fmi2SerializeFMUstate", STATEFUL)
    if (!serializedState) { guard_log(I, fmi2Error, "%s: serializedState is NULL", fn_); return fmi2Error; }
    if (!(S = state_of(I, fn_, FMUstate))) return fmi2Error;
    if (!(payload = payload_of(I, fn_, S, &n))) return fmi2Error;
    h = header_size(I->model);
    if (size != h + n) {
        free(payload);
        guard_log(I, fmi2Error, "%s: size = %zu, but the state takes %zu bytes (fmi2SerializedFMUstateSize)", fn_,
                  size, h + n);
        return fmi2Error;
    }
    o = (unsigned char *)serializedState;
    memcpy(o, STATE_MAGIC, 8); o += 8;
    u = (uint32_t)strlen(I->model->guid); memcpy(o, &u, 4); o += 4;
    memcpy(o, I->model->guid, u); o += u;
    u = (uint32_t)S->fmi_state; memcpy(o, &u, 4); o += 4;
    u = (uint32_t)S->time_known; memcpy(o, &u, 4); o += 4;
    memcpy(o, &S->time, 8); o += 8;
    len = n; memcpy(o, &len, 8); o += 8;
    u = flx_crc32(payload, n); memcpy(o, &u, 4); o += 4;
    memcpy(o, payload, n);
    free(payload);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    const unsigned char *p = (const unsigned char *)serializedState;
    uint32_t glen, fmi_state, known, crc;
    uint64_t len;
    double t;
    fmi2FMUstate got = NULL;
    fmi2Status s;
    State *S;
    BEGIN("fmi2DeSerializeFMUstate", STATEFUL)
    if (!FMUstate || (!serializedState && size)) { guard_log(I, fmi2Error, "%s: NULL argument", fn_); return fmi2Error; }
    if (size < header_size(I->model) || memcmp(p, STATE_MAGIC, 8)) {
        guard_log(I, fmi2Error, "%s: the %zu bytes are not a serialized state of this FMU", fn_, size);
        return fmi2Error;
    }
    memcpy(&glen, p + 8, 4);
    if (glen != strlen(I->model->guid) || memcmp(p + 12, I->model->guid, glen)) {
        guard_log(I, fmi2Error, "%s: the state is from another FMU (its GUID differs)", fn_);
        return fmi2Error;
    }
    p += 12 + glen;
    memcpy(&fmi_state, p, 4); memcpy(&known, p + 4, 4); memcpy(&t, p + 8, 8); memcpy(&len, p + 16, 8);
    memcpy(&crc, p + 24, 4);
    p += 28;
    if (len != size - header_size(I->model) || len > MAX_STATE_BYTES || flx_crc32(p, (size_t)len) != crc ||
        !(fmi_state == ST_INSTANTIATED || fmi_state == ST_INIT || fmi_state == ST_STEP ||
          fmi_state == ST_TERMINATED) || known > 1 || (known && !isfinite(t))) {
        guard_log(I, fmi2Error, "%s: the serialized state is damaged (length, checksum or header)", fn_);
        return fmi2Error;
    }
    I->worst = fmi2OK;
    s = finish(I, fn_, inner.DeSerializeFMUstate(I->inner, (const fmi2Byte *)p, (size_t)len, &got), 0);
    if (s > fmi2Warning) return s;
    S = calloc(1, sizeof *S);
    if (!S) { inner.FreeFMUstate(I->inner, &got); guard_log(I, fmi2Error, "%s: out of memory", fn_); return fmi2Error; }
    S->owner = I;
    S->model = I->model;
    S->inner = got;
    S->fmi_state = (int)fmi_state;
    S->time = t;
    S->time_known = (int)known;
    pthread_mutex_lock(&g_lock);
    S->next = g_states;
    g_states = S;
    pthread_mutex_unlock(&g_lock);
    *FMUstate = S;
    return fmi2OK;
}

/* ------------------------------------------------------------------ not supported */
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    BEGIN("fmi2GetDirectionalDerivative", ST_LIVE | ST_DEAD)
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    guard_log(I, fmi2Error, "%s is not supported (providesDirectionalDerivative is false)", fn_);
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    BEGIN("fmi2SetRealInputDerivatives", ST_LIVE | ST_DEAD)
    (void)vr; (void)nvr; (void)order; (void)value;
    guard_log(I, fmi2Error, "%s is not supported (canInterpolateInputs is false)", fn_);
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    BEGIN("fmi2GetRealOutputDerivatives", ST_LIVE | ST_DEAD)
    (void)vr; (void)nvr; (void)order; (void)value;
    guard_log(I, fmi2Error, "%s is not supported (maxOutputDerivativeOrder is 0)", fn_);
    return fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN("fmi2CancelStep", ST_LIVE | ST_DEAD)
    guard_log(I, fmi2Error, "%s is not supported: fmi2DoStep never returns fmi2Pending", fn_);
    return fmi2Error;
}

/* ------------------------------------------------------------------ stepping */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    double t = currentCommunicationPoint, h = communicationStepSize, floor_h;
    fmi2Status s;
    BEGIN("fmi2DoStep", ST_STEP)
    if (!isfinite(t)) {
        guard_log(I, fmi2Error, "%s: currentCommunicationPoint = %g is not finite", fn_, t);
        return fmi2Error;
    }
    if (!(isfinite(h) && h > 0)) {
        guard_log(I, fmi2Error, "%s: communicationStepSize = %g must be > 0 and finite", fn_, h);
        return fmi2Error;
    }
    if (!isfinite(t + h) || !(t + h > t)) {
        guard_log(I, fmi2Error, "%s: the step's end, currentCommunicationPoint + communicationStepSize = %.17g + "
                  "%.17g s, is not a finite time after its start", fn_, t, h);
        return fmi2Error;
    }
    floor_h = MIN_STEP * (fabs(t) > 1.0 ? fabs(t) : 1.0);
    if (I->time_known && fabs(t - I->time) > 1e-9 * (fabs(t) > 1.0 ? fabs(t) : 1.0)) {
        guard_log(I, fmi2Error, "%s: currentCommunicationPoint = %.17g s is not the FMU's time %.17g s "
                  "(fmi2SetFMUstate goes back to a saved time)", fn_, t, I->time);
        return fmi2Error;
    }
    if (h < floor_h) {
        /* too short for double precision to resolve at t (a host's last step to a stop time its sum
           of steps missed by round-off): the state would move by less than its round-off, so it
           stays, and only the time goes on */
        I->time = t + h;
        I->time_known = 1;
        return fmi2OK;
    }
    I->worst = fmi2OK;
    s = inner.DoStep(I->inner, t, h, noSetFMUStatePriorToCurrentPoint);
    if (s == fmi2Discard || (s <= fmi2Warning && I->worst >= fmi2Error && I->worst < fmi2Fatal))
        return fmi2Discard; /* the slave left its state as before the step */
    s = finish(I, fn_, s, ST_ERROR);
    if (s <= fmi2Warning) {
        I->time = t + h;
        I->time_known = 1;
    }
    return s;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    BEGIN("fmi2GetStatus", ST_STEP | ST_TERMINATED | ST_ERROR)
    (void)s; (void)value;
    guard_log(I, fmi2Discard, "%s: no status is available (fmi2DoStep never returns fmi2Pending)", fn_);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    BEGIN("fmi2GetRealStatus", ST_STEP | ST_TERMINATED | ST_ERROR)
    if (!value) { guard_log(I, fmi2Error, "%s: value is NULL", fn_); return fmi2Error; }
    if (s == fmi2LastSuccessfulTime && I->time_known) { *value = I->time; return fmi2OK; }
    guard_log(I, fmi2Discard, "%s: status kind %d is not available", fn_, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    BEGIN("fmi2GetIntegerStatus", ST_STEP | ST_TERMINATED | ST_ERROR)
    (void)value;
    guard_log(I, fmi2Discard, "%s: status kind %d is not available", fn_, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    BEGIN("fmi2GetBooleanStatus", ST_STEP | ST_TERMINATED | ST_ERROR)
    if (!value) { guard_log(I, fmi2Error, "%s: value is NULL", fn_); return fmi2Error; }
    if (s == fmi2Terminated) {
        /* a discarded step leaves the state as it was: the slave can go on */
        *value = I->state == ST_TERMINATED ? fmi2True : fmi2False;
        return fmi2OK;
    }
    guard_log(I, fmi2Discard, "%s: status kind %d is not available", fn_, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    BEGIN("fmi2GetStringStatus", ST_STEP | ST_TERMINATED | ST_ERROR)
    (void)value;
    guard_log(I, fmi2Discard, "%s: status kind %d is not available", fn_, (int)s);
    return fmi2Discard;
}
