/* the C tests' one assertion macro: counts, prints the failures, main ends with DONE() */
#ifndef MSM_TEST_CHECK_H
#define MSM_TEST_CHECK_H
#include <stdio.h>
static int n_pass, n_fail;
#define CHECK(c) do { if (c) n_pass++; else { n_fail++; \
    fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #c); } } while (0)
#define DONE() (printf("%d passed, %d failed\n", n_pass, n_fail), n_fail ? 1 : 0)
#endif
