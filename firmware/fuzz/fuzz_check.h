/* CHECK for the fuzz harnesses: a violated property names itself (file:line and the
 * expression) on stderr, then traps, so libFuzzer reports the input as a crash. */
#ifndef SL_FUZZ_CHECK_H
#define SL_FUZZ_CHECK_H

#include <stdio.h>

__attribute__((noreturn)) static inline void sl_fuzz_fail(const char *file, int line, const char *expr)
{
    fprintf(stderr, "%s:%d: property violated: %s\n", file, line, expr);
    __builtin_trap();
}

#define CHECK(c) do { if (!(c)) sl_fuzz_fail(__FILE__, __LINE__, #c); } while (0)

#endif
