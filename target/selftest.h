/* msmtarget --selftest: write `amps` for `seconds` (paced at fs), read back each period,
 * print both with units on `out`, then 0 A. 0 ok, -1 an I/O call failed. */
#ifndef MSM_SELFTEST_H
#define MSM_SELFTEST_H

#include <stdio.h>

#include "io.h"

int msm_io_selftest(struct msm_io *io, double amps, double seconds, double fs, FILE *out);

#endif
