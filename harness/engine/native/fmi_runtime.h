/* What both FMI guards (fmi2_guard.c, fmi3_guard.c) share: Python for a host that has none, the
 * runtime file resources/flexarm_runtime.txt, resource folders, and small utilities. Compiled
 * into each guard (harness/engine/native.py); nothing here is exported from the library.
 *
 * Python for any host: the export libraries of pythonfmu and pythonfmu3 use the Python C API of
 * the host process without linking libpython, so a host without Python (OpenModelica, Dymola,
 * Simulink, a plain C program) could not load them. flx_ensure_python() opens the libpython the
 * FMU was built with (the runtime file's "python" lines; the environment variable FLEXARM_PYTHON
 * names another interpreter or libpython) with RTLD_GLOBAL, initializes it without signal
 * handlers, adds the recorded site-packages and releases the GIL. A Python host's interpreter is
 * used as it is. The interpreter is never finalized.
 */
#ifndef FLEXARM_FMI_RUNTIME_H
#define FLEXARM_FMI_RUNTIME_H

#include <stddef.h>
#include <stdint.h>

#define FLX_RUNTIME_FILE "flexarm_runtime.txt"

/* The Python an FMU was built with (the runtime file's "python" lines). */
typedef struct {
    char *executable, *libpython, *home;
    char **site;
    size_t n_site;
} FlxPython;

/* A copy of s (malloc); NULL if out of memory. */
char *flx_dup(const char *s);
int flx_is_dir(const char *path);
int flx_is_file(const char *path);

/* The resources folder named by ``location`` as a path without a trailing slash (malloc); NULL
 * if it is not a local folder. A file: URI (file:///path, file://localhost/path, file:/path) is
 * percent-decoded; any other text is a path: FMI 2.0's fmuResourceLocation is a URI (plain_path
 * 0: a plain path is decoded too), FMI 3.0's resourcePath a plain path (plain_path 1: taken as it is). */
char *flx_resources_path(const char *location, int plain_path);

/* The whole text file ``path`` (malloc, NUL-terminated, at most 16 MiB); NULL with err filled. */
char *flx_read_text(const char *path, char *err, size_t errn);

/* Splits ``line`` at tabs into at most ``max`` fields (in place); returns their number. */
int flx_fields(char *line, char **f, int max);

/* A "python" line of the runtime file (fields f[0] == "python", n == 3): stored in py. 1 if it was one. */
int flx_python_line(FlxPython *py, char **f, int n);
void flx_python_free(FlxPython *py);

/* Python in this process, ready for the export library (see the top of this file). 1 if it is;
 * else 0 with err saying what is missing. Thread-safe; done once per FMU binary (another FMU's
 * binary in the same process finds the interpreter the first one started). */
int flx_ensure_python(const FlxPython *py, char *err, size_t errn);

/* The path of the file ``name`` in the folder of the library this code is linked into. */
int flx_beside_this_library(const char *name, char *path, size_t n);

uint32_t flx_crc32(const unsigned char *p, size_t n);

/* Text a host passes (instance names, GUIDs, paths, categories, String values) reaches Python,
 * which decodes it as strict UTF-8: a string that is not (a Latin-1 byte, a truncated sequence,
 * an overlong form, a surrogate, above U+10FFFF) would make the export library hand Python a
 * NULL object and end the host. */

/* 1 if ``s`` (not NULL) is valid UTF-8 of at most ``max`` bytes, else 0. */
int flx_utf8_ok(const char *s, size_t max);

/* ``s`` for a log line or a name: every byte that is not part of valid UTF-8, every control
 * character and the backslash written as \xNN, at most ``n`` - 1 bytes (cut with "..."); "(NULL)"
 * for NULL. Returns ``out``. */
char *flx_escape(const char *s, char *out, size_t n);

/* flx_escape into a new buffer large enough for all of ``s`` (malloc); NULL if out of memory. */
char *flx_escape_dup(const char *s);

#endif
