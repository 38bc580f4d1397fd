/* What both FMI guards share (see fmi_runtime.h). */
#define _GNU_SOURCE
#include "fmi_runtime.h"

#include <dlfcn.h>
#include <errno.h>
#include <glob.h>
#include <limits.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

/* ------------------------------------------------------------------ small utilities */
char *flx_dup(const char *s) {
    size_t n = strlen(s) + 1;
    char *d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

int flx_is_dir(const char *p) {
    struct stat st;
    return p && stat(p, &st) == 0 && S_ISDIR(st.st_mode);
}

int flx_is_file(const char *p) {
    struct stat st;
    return p && stat(p, &st) == 0 && S_ISREG(st.st_mode);
}

static int hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

char *flx_resources_path(const char *location, int plain_path) {
    const char *p = location;
    char *out, *o;
    size_t n;
    int decode = 1;
    if (!location) return NULL;
    if (!strncmp(p, "file://localhost/", 17)) p += 16;
    else if (!strncmp(p, "file:///", 8)) p += 7;
    else if (!strncmp(p, "file:/", 6)) p += 5;
    else if (!strncmp(p, "file:", 5)) return NULL; /* file://host/...: not local */
    else decode = !plain_path;
    if (*p != '/') return NULL;
    n = strlen(p);
    if (n >= PATH_MAX) return NULL;
    out = o = malloc(n + 1);
    if (!out) return NULL;
    while (*p) {
        if (decode && p[0] == '%' && hexval(p[1]) >= 0 && hexval(p[2]) >= 0) {
            *o++ = (char)(hexval(p[1]) * 16 + hexval(p[2]));
            p += 3;
        } else {
            *o++ = *p++;
        }
    }
    *o = 0;
    while (o > out + 1 && o[-1] == '/') *--o = 0;
    /* an encoded NUL, or a path Python cannot decode (the slave gets it as text) */
    if (strlen(out) != (size_t)(o - out) || !flx_utf8_ok(out, PATH_MAX) || !flx_is_dir(out)) { free(out); return NULL; }
    return out;
}

char *flx_read_text(const char *path, char *err, size_t errn) {
    FILE *fh = fopen(path, "rb");
    long size;
    char *text;
    if (!fh) { snprintf(err, errn, "cannot read %s: %s", path, strerror(errno)); return NULL; }
    if (fseek(fh, 0, SEEK_END) || (size = ftell(fh)) < 0 || size > (16L << 20) || fseek(fh, 0, SEEK_SET)) {
        fclose(fh);
        snprintf(err, errn, "%s: unreadable or too large", path);
        return NULL;
    }
    text = malloc((size_t)size + 1);
    if (!text || fread(text, 1, (size_t)size, fh) != (size_t)size) {
        fclose(fh);
        free(text);
        snprintf(err, errn, "%s: read failed", path);
        return NULL;
    }
    fclose(fh);
    text[size] = 0;
    return text;
}

int flx_fields(char *line, char **f, int max) {
    int n = 0;
    f[n++] = line;
    for (char *p = line; *p && n < max; p++)
        if (*p == '\t') { *p = 0; f[n++] = p + 1; }
    return n;
}

uint32_t flx_crc32(const unsigned char *p, size_t n) {
    uint32_t c = 0xFFFFFFFFu;
    for (size_t i = 0; i < n; i++) {
        c ^= p[i];
        for (int k = 0; k < 8; k++) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
    }
    return ~c;
}

/* The length (1 to 4) of the valid UTF-8 sequence at ``s``, 0 if there is none (or s is at its NUL). */
static size_t utf8_sequence(const unsigned char *s) {
    unsigned c = s[0], cp, min;
    size_t n;
    if (c == 0) return 0;
    if (c < 0x80) return 1;
    if (c >= 0xC2 && c <= 0xDF) { n = 1; cp = c & 0x1Fu; min = 0x80; }
    else if ((c & 0xF0) == 0xE0) { n = 2; cp = c & 0x0Fu; min = 0x800; }
    else if (c >= 0xF0 && c <= 0xF4) { n = 3; cp = c & 0x07u; min = 0x10000; }
    else return 0;
    for (size_t k = 1; k <= n; k++) { /* a NUL ends it too: (0 & 0xC0) != 0x80 */
        if ((s[k] & 0xC0) != 0x80) return 0;
        cp = (cp << 6) | (s[k] & 0x3Fu);
    }
    if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return 0;
    return n + 1;
}

int flx_utf8_ok(const char *str, size_t max) {
    const unsigned char *s = (const unsigned char *)str;
    size_t i = 0, n;
    if (!s) return 0;
    while (s[i]) {
        if (!(n = utf8_sequence(s + i))) return 0;
        i += n;
        if (i > max) return 0;
    }
    return 1;
}

char *flx_escape(const char *str, char *out, size_t n) {
    const unsigned char *s = (const unsigned char *)str;
    size_t o = 0, k;
    if (n == 0) return out;
    if (!s) { snprintf(out, n, "(NULL)"); return out; }
    while (*s) {
        size_t len = utf8_sequence(s);
        int plain = len > 1 || (len == 1 && *s >= 0x20 && *s != 0x7F && *s != '\\');
        size_t need = plain ? len : 4;
        if (o + need + 4 > n) { /* no room for this and "...": cut */
            if (n >= 4) { while (o + 4 > n) o--; memcpy(out + o, "...", 3); o += 3; }
            break;
        }
        if (plain) { for (k = 0; k < len; k++) out[o++] = (char)s[k]; s += len; }
        else { snprintf(out + o, 5, "\\x%02x", *s); o += 4; s++; }
    }
    out[o < n ? o : n - 1] = 0;
    return out;
}

char *flx_escape_dup(const char *s) {
    size_t n = s ? 4 * strlen(s) + 8 : 8;
    char *out = malloc(n);
    return out ? flx_escape(s, out, n) : NULL;
}

int flx_beside_this_library(const char *name, char *path, size_t n) {
    Dl_info info;
    char *slash;
    if (!dladdr((void *)&flx_beside_this_library, &info) || !info.dli_fname) return 0;
    if (strlen(info.dli_fname) + strlen(name) + 2 > n) return 0;
    snprintf(path, n, "%s", info.dli_fname);
    if ((slash = strrchr(path, '/'))) slash[1] = 0; else path[0] = 0;
    strncat(path, name, n - strlen(path) - 1);
    return 1;
}

/* ------------------------------------------------------------------ the runtime file's Python */
int flx_python_line(FlxPython *py, char **f, int n) {
    char **slot = NULL;
    if (n != 3 || strcmp(f[0], "python")) return 0;
    if (!strcmp(f[1], "executable")) slot = &py->executable;
    else if (!strcmp(f[1], "libpython")) slot = &py->libpython;
    else if (!strcmp(f[1], "home")) slot = &py->home;
    if (slot) {
        free(*slot);
        *slot = flx_dup(f[2]);
    } else if (!strcmp(f[1], "site")) {
        char **site = realloc(py->site, (py->n_site + 1) * sizeof *site);
        if (site) {
            py->site = site;
            if ((site[py->n_site] = flx_dup(f[2])) != NULL) py->n_site++;
        }
    }
    return 1;
}

void flx_python_free(FlxPython *py) {
    for (size_t k = 0; k < py->n_site; k++) free(py->site[k]);
    free(py->site);
    free(py->executable);
    free(py->libpython);
    free(py->home);
    memset(py, 0, sizeof *py);
}

/* ------------------------------------------------------------------ Python */
typedef int (*IntVoid)(void);
typedef void (*InitEx)(int);
typedef void *(*PtrVoid)(void);
typedef int (*RunString)(const char *, void *);

static pthread_mutex_t g_python_lock = PTHREAD_MUTEX_INITIALIZER;

/* FLEXARM_PYTHON: an interpreter (a venv's bin/python works) or a libpython file. Fills the
 * library, the home (prefix) and a site-packages folder, if any. */
static int python_from_env(const char *spec, char *lib, char *home, char *site, char *err, size_t errn) {
    char real[PATH_MAX], buf[PATH_MAX], *slash;
    const char *base = strrchr(spec, '/');
    glob_t g;
    site[0] = 0;
    base = base ? base + 1 : spec;
    if (!realpath(spec, real)) { snprintf(err, errn, "FLEXARM_PYTHON=%s: %s", spec, strerror(errno)); return 0; }
    if (!strncmp(base, "libpython", 9)) {
        snprintf(lib, PATH_MAX, "%s", real);
    } else {
        /* <prefix>/bin/python3 -> <prefix>/lib/libpython3.*.so* */
        snprintf(buf, sizeof buf, "%s", real);
        if ((slash = strrchr(buf, '/'))) *slash = 0;
        if ((slash = strrchr(buf, '/'))) *slash = 0;
        snprintf(home, PATH_MAX, "%s", buf);
        {
            char pattern[PATH_MAX + 32];
            snprintf(pattern, sizeof pattern, "%s/lib/libpython3*.so*", home);
            if (glob(pattern, 0, NULL, &g) != 0) g.gl_pathc = 0;
        }
        if (g.gl_pathc == 0) {
            snprintf(err, errn, "FLEXARM_PYTHON=%s: no shared libpython under %s/lib (a Python built "
                     "with --enable-shared is needed)", spec, home);
            return 0;
        }
        snprintf(lib, PATH_MAX, "%s", g.gl_pathv[0]);
        globfree(&g);
        /* a virtual environment: <venv>/pyvenv.cfg next to bin/ */
        snprintf(buf, sizeof buf, "%s", spec);
        if ((slash = strrchr(buf, '/'))) *slash = 0;
        if ((slash = strrchr(buf, '/'))) *slash = 0;
        {
            char cfg[PATH_MAX + 32];
            snprintf(cfg, sizeof cfg, "%s/pyvenv.cfg", buf);
            if (flx_is_file(cfg)) {
                snprintf(cfg, sizeof cfg, "%s/lib/python3*/site-packages", buf);
                if (glob(cfg, 0, NULL, &g) == 0 && g.gl_pathc > 0) snprintf(site, PATH_MAX, "%s", g.gl_pathv[0]);
                globfree(&g);
            }
        }
        return 1;
    }
    /* <prefix>/lib/libpython...: the home is <prefix> */
    snprintf(buf, sizeof buf, "%s", lib);
    if ((slash = strrchr(buf, '/'))) *slash = 0;
    if ((slash = strrchr(buf, '/'))) *slash = 0;
    snprintf(home, PATH_MAX, "%s", buf);
    return 1;
}

static void append_hex(char *dst, size_t n, const char *s) {
    size_t len = strlen(dst);
    for (; *s && len + 3 < n; s++, len += 2) sprintf(dst + len, "%02x", (unsigned char)*s);
}

int flx_ensure_python(const FlxPython *py, char *err, size_t errn) {
    static int ready = 0;
    IntVoid is_initialized;
    void *lib = RTLD_DEFAULT;
    char libpath[PATH_MAX] = "", home[PATH_MAX] = "", site[PATH_MAX] = "";
    const char *spec = getenv("FLEXARM_PYTHON");
    int use_recorded = 1;
    pthread_mutex_lock(&g_python_lock);
    if (ready) goto done;
    /* a Python host (fmpy, libcosimpy) already has the C API in the process: use that one */
    is_initialized = (IntVoid)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!is_initialized) {
        if (spec && *spec) {
            if (!python_from_env(spec, libpath, home, site, err, errn)) goto done;
            use_recorded = 0;
        } else if (py->libpython && *py->libpython) {
            snprintf(libpath, sizeof libpath, "%s", py->libpython);
            if (py->home) snprintf(home, sizeof home, "%s", py->home);
        } else {
            snprintf(err, errn, "the process has no Python and this FMU was built with a Python without a "
                     "shared libpython; set FLEXARM_PYTHON to a Python 3 interpreter built with --enable-shared");
            goto done;
        }
        lib = dlopen(libpath, RTLD_NOW | RTLD_GLOBAL);
        if (!lib) {
            snprintf(err, errn, "cannot load Python (%s): %s; set FLEXARM_PYTHON to the Python 3 interpreter "
                     "(or libpython) that has numpy, scipy and numba", libpath, dlerror());
            goto done;
        }
        is_initialized = (IntVoid)dlsym(lib, "Py_IsInitialized");
        if (!is_initialized) { snprintf(err, errn, "%s has no Py_IsInitialized", libpath); goto done; }
    }
    if (!is_initialized()) {
        InitEx init = (InitEx)dlsym(lib, "Py_InitializeEx");
        PtrVoid save = (PtrVoid)dlsym(lib, "PyEval_SaveThread");
        RunString run = (RunString)dlsym(lib, "PyRun_SimpleStringFlags");
        const char *old = getenv("PYTHONHOME");
        char *saved = old ? flx_dup(old) : NULL;
        char code[16384];
        size_t k;
        if (!init || !save || !run) {
            snprintf(err, errn, "%s lacks the Python C API", libpath[0] ? libpath : "the process");
            free(saved);
            goto done;
        }
        /* the prefix of that Python, for this initialization only (the host's environment is restored) */
        if (home[0]) setenv("PYTHONHOME", home, 1);
        init(0); /* no signal handlers: the host keeps its own */
        if (saved) setenv("PYTHONHOME", saved, 1); else unsetenv("PYTHONHOME");
        free(saved);
        /* the site-packages the FMU was built with (or FLEXARM_PYTHON's virtual environment) */
        snprintf(code, sizeof code, "import site, sys\nfor d in [");
        for (k = 0; use_recorded && k < py->n_site; k++) {
            strncat(code, "'", sizeof code - strlen(code) - 1);
            append_hex(code, sizeof code - 64, py->site[k]);
            strncat(code, "',", sizeof code - strlen(code) - 1);
        }
        if (site[0]) {
            strncat(code, "'", sizeof code - strlen(code) - 1);
            append_hex(code, sizeof code - 64, site);
            strncat(code, "',", sizeof code - strlen(code) - 1);
        }
        strncat(code, "]:\n    site.addsitedir(bytes.fromhex(d).decode())\n"
                      "if not getattr(sys, 'argv', None):\n    sys.argv = ['']\n",
                sizeof code - strlen(code) - 1);
        run(code, NULL);
        save(); /* release the GIL: the export library takes it with PyGILState_Ensure, from any thread */
    }
    ready = 1;
done:
    pthread_mutex_unlock(&g_python_lock);
    return ready;
}
