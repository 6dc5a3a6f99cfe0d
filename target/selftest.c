/* msmtarget --selftest: a small current out, the reading back, then 0 A (selftest.h). */
#include "selftest.h"

#include <errno.h>
#include <math.h>
#include <time.h>

int msm_io_selftest(struct msm_io *io, double amps, double seconds, double fs, FILE *out)
{
    double h, y = NAN, x;
    long n = lround(seconds * fs);
    if (n < 1)
        n = 1;
    long period = lround(1e9 / fs);
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    double sum = 0.0;
    long got = 0;
    int rc = 0;
    for (long i = 0; i < n; i++) {
        if (io->write(io, amps, &h) != 0) {
            fprintf(out, "msmtarget: selftest: %s: writing %.3f A failed\n", io->name, amps);
            rc = -1;
            break;
        }
        t.tv_nsec += period;
        while (t.tv_nsec >= 1000000000L) {
            t.tv_nsec -= 1000000000L;
            t.tv_sec++;
        }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL) == EINTR)
            ;
        if (io->read(io, &y, &x) != 0) {
            fprintf(out, "msmtarget: selftest: %s: reading failed\n", io->name);
            rc = -1;
            break;
        }
        sum += y;
        got++;
    }
    (void)io->write(io, 0.0, &h);
    double y0 = NAN;
    int r0 = io->read(io, &y0, &x);
    if (got)
        fprintf(out, "msmtarget: selftest: %s: wrote %.4f A for %.3f s; read %.6e m (last), "
                "%.6e m (mean of %ld); after 0 A: %.6e m%s\n", io->name, amps,
                (double)got / fs, y, sum / (double)got, got, y0, r0 ? " (read failed)" : "");
    return rc;
}
