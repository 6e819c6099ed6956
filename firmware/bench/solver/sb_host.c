/* Host platform hooks of the solver bench: stdout, no in-process counting (callgrind counts
 * sb_ours_step / sb_osqp_step from outside). */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

int sb_main(void);
void sb_puts(const char *s) { fputs(s, stdout); fflush(stdout); }
void sb_count_begin(void) {}
uint64_t sb_count_end(void) { return 0u; }
void sb_exit(int ok) { (void)ok; }
int main(void) { return sb_main(); }
