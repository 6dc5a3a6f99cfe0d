/* The hysteresis models of msmctl/blocks/hysteresis/_kernels.py, in C.
 *
 * Every expression is written as the numba kernel writes it, operand for operand and in the
 * same order (C evaluates a*b + c*d + e left to right as Python does; the Makefile turns off
 * contraction into fused multiply-adds), so the outputs are bit-identical. Python's
 * min(a, b) / max(a, b) (and numba's: a select on `b < a` / `b > a`) return `a` unless `b`
 * is strictly smaller / larger: MIN2 and MAX2 below are exactly that, NaN cases included.
 *
 * Unlike the numba kernel every array index is checked: an index that would leave its
 * array sets *ok = 0 and the step returns NaN without touching memory. */
#include <math.h>
#include <string.h>

#include "msm.h"

#define MIN2(a, b) ((b) < (a) ? (b) : (a))
#define MAX2(a, b) ((b) > (a) ? (b) : (a))

/* the fast evaluator's layout constants (FAST_HEADER_F, FAST_HEADER_I, the sentinels) */
#define FAST_HF 5
#define FAST_HI 1
#define FAST_SENTINEL_MAX ((int64_t)1 << 62)
#define FAST_SENTINEL_MIN ((int64_t)-1)

/* counts the step functions accept: far beyond any model, small enough that no offset
 * computed from them overflows int64 */
#define COUNT_MAX ((int64_t)1 << 30)

/* a * b without overflow; 0 on overflow */
static int mul_u64(uint64_t a, uint64_t b, uint64_t *out)
{
    if (a != 0 && b > UINT64_MAX / a)
        return 0;
    *out = a * b;
    return 1;
}

static int add_u64(uint64_t a, uint64_t b, uint64_t *out)
{
    if (b > UINT64_MAX - a)
        return 0;
    *out = a + b;
    return 1;
}

static int all_finite(const double *v, uint64_t n)
{
    for (uint64_t i = 0; i < n; i++)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

static int nondecreasing(const double *v, uint64_t n)
{
    for (uint64_t i = 1; i < n; i++)
        if (!(v[i] >= v[i - 1]))
            return 0;
    return 1;
}

static int increasing(const double *v, uint64_t n)
{
    for (uint64_t i = 1; i < n; i++)
        if (!(v[i] > v[i - 1]))
            return 0;
    return 1;
}

int msm_hyst_check(int64_t kind, const double *pf, uint64_t npf, const int64_t *pi,
                   uint64_t npi, const double *sf, uint64_t nsf, const int64_t *si,
                   uint64_t nsi)
{
    if (!all_finite(pf, npf) || !all_finite(sf, nsf))
        return MSM_R_NONFINITE;
    uint64_t need;
    switch (kind) {
    case MSM_KIND_RELAY: {
        /* pf = [scale, offset, alpha(L), beta(L), w(L)], pi = [L], sf = gamma(L) */
        if (npi != 1 || pi[0] < 1 || pi[0] > COUNT_MAX)
            return MSM_R_LAYOUT;
        uint64_t L = (uint64_t)pi[0];
        if (npf != 2 + 3 * L || nsf != L || nsi != 0)
            return MSM_R_LAYOUT;
        for (uint64_t i = 0; i < L; i++)
            if (sf[i] != 1.0 && sf[i] != -1.0)
                return MSM_R_LAYOUT;
        return MSM_OK;
    }
    case MSM_KIND_FAST: {
        /* pf = [scale, offset, total, ia, ib, T((na+1)(nb+1)), A(na), B(nb)],
         * pi = [na, nb, cap], sf = Y(cap), si = [k, (c, p, s) * cap] */
        if (npi != 3)
            return MSM_R_LAYOUT;
        int64_t na = pi[0], nb = pi[1], cap = pi[2];
        if (na < 1 || nb < 1 || cap < 2 || na > COUNT_MAX || nb > COUNT_MAX || cap > COUNT_MAX)
            return MSM_R_LAYOUT;
        uint64_t nt;
        if (!mul_u64((uint64_t)na + 1, (uint64_t)nb + 1, &nt) || !add_u64(nt, FAST_HF, &need) ||
            !add_u64(need, (uint64_t)na + (uint64_t)nb, &need))
            return MSM_R_LAYOUT;
        if (npf != need || nsf != (uint64_t)cap || nsi != 1 + 3 * (uint64_t)cap)
            return MSM_R_LAYOUT;
        /* the sorted distinct thresholds; the counting relies on their order */
        const double *A = pf + FAST_HF + nt;
        if (!nondecreasing(A, (uint64_t)na) || !nondecreasing(A + na, (uint64_t)nb))
            return MSM_R_LAYOUT;
        /* the stack: top within 1..cap-1 (entry 1 is the minimum sentinel), ranks of
         * the entries in use within the table */
        int64_t k = si[0];
        if (k < 1 || k >= cap)
            return MSM_R_LAYOUT;
        if (si[FAST_HI] != FAST_SENTINEL_MAX || si[FAST_HI + 3] != FAST_SENTINEL_MIN)
            return MSM_R_LAYOUT;
        for (int64_t j = 0; j <= k; j++) {
            int64_t p = si[FAST_HI + 3 * j + 1], s = si[FAST_HI + 3 * j + 2];
            if (p < 0 || p > na || s < 0 || s > nb)
                return MSM_R_LAYOUT;
        }
        return MSM_OK;
    }
    case MSM_KIND_PIECEWISE: {
        /* pf = [rise_u(nr), rise_y(nr), fall_u(nd), fall_y(nd)], pi = [nr, nd], sf = [y] */
        if (npi != 2 || pi[0] < 2 || pi[1] < 2 || pi[0] > COUNT_MAX || pi[1] > COUNT_MAX)
            return MSM_R_LAYOUT;
        uint64_t nr = (uint64_t)pi[0], nd = (uint64_t)pi[1];
        if (npf != 2 * nr + 2 * nd || nsf != 1 || nsi != 0)
            return MSM_R_LAYOUT;
        if (!increasing(pf, nr) || !increasing(pf + 2 * nr, nd))
            return MSM_R_LAYOUT;
        return MSM_OK;
    }
    case MSM_KIND_KP: {
        /* pf = [offset, alpha(m), beta(m), w(m), widths(m)], pi = [m], sf = g(m) */
        if (npi != 1 || pi[0] < 1 || pi[0] > COUNT_MAX)
            return MSM_R_LAYOUT;
        uint64_t m = (uint64_t)pi[0];
        if (npf != 1 + 4 * m || nsf != m || nsi != 0)
            return MSM_R_LAYOUT;
        for (uint64_t i = 0; i < m; i++)
            if (!(pf[1 + 3 * m + i] >= 0.0))
                return MSM_R_LAYOUT;
        return MSM_OK;
    }
    default:
        return MSM_R_LAYOUT;
    }
}

/* ---- relays: _preisach_relay_step ---- */
static double relay_step(struct msm_hyst *m, double x, int *ok)
{
    if (m->npi < 1 || m->pi[0] < 0 || m->pi[0] > COUNT_MAX)
        goto bad;
    int64_t n = m->pi[0];
    if ((uint64_t)n > m->nsf || 2 + 3 * (uint64_t)n > m->npf)
        goto bad;
    const double *pf = m->pf;
    double *state = m->sf;
    double acc = 0.0;
    for (int64_t i = 0; i < n; i++) {
        /* relay_rule: x <= beta wins; a store only on a switch */
        if (x <= pf[2 + n + i])
            state[i] = -1;
        else if (x >= pf[2 + i])
            state[i] = 1;
        acc += pf[2 + 2 * n + i] * state[i];
    }
    return pf[1] + pf[0] * acc;
bad:
    *ok = 0;
    return NAN;
}

/* ---- fast Preisach evaluator: _count_le, _count_lt, _preisach_fast_step ---- */

/* numba's int(v) of the spacing guess is a float-to-int64 conversion; out of range (or
 * NaN) it is x86's 0x8000000000000000, which the clamp below turns into 1, as it does 0:
 * so 0 there gives the same guess without C's undefined conversion. (The guess only sets
 * where the exact correction loops start; on sorted values they end at the same count.) */
static int64_t guess_index(double v)
{
    if (v > -9.0e18 && v < 9.0e18)
        return (int64_t)v;
    return 0;
}

static int64_t count_le(const double *pf, int64_t off, int64_t n, double inv_step, double x)
{
    int64_t g;
    if (x < pf[off]) {
        g = 0;
    } else if (x >= pf[off + n - 1]) {
        g = n;
    } else if (inv_step > 0.0) {
        int64_t t = guess_index((x - pf[off]) * inv_step) + 1;
        t = MAX2(t, 1);
        g = MIN2(t, n - 1);
        while (g < n && pf[off + g] <= x)
            g += 1;
        while (g > 0 && pf[off + g - 1] > x)
            g -= 1;
    } else {
        int64_t lo = 0, hi = n;
        while (lo < hi) {
            int64_t mid = (lo + hi) >> 1;
            if (pf[off + mid] <= x)
                lo = mid + 1;
            else
                hi = mid;
        }
        g = lo;
    }
    return g;
}

static int64_t count_lt(const double *pf, int64_t off, int64_t n, double inv_step, double x)
{
    int64_t g;
    if (x <= pf[off]) {
        g = 0;
    } else if (x > pf[off + n - 1]) {
        g = n;
    } else if (inv_step > 0.0) {
        int64_t t = guess_index((x - pf[off]) * inv_step) + 1;
        t = MAX2(t, 1);
        g = MIN2(t, n - 1);
        while (g < n && pf[off + g] < x)
            g += 1;
        while (g > 0 && pf[off + g - 1] >= x)
            g -= 1;
    } else {
        int64_t lo = 0, hi = n;
        while (lo < hi) {
            int64_t mid = (lo + hi) >> 1;
            if (pf[off + mid] < x)
                lo = mid + 1;
            else
                hi = mid;
        }
        g = lo;
    }
    return g;
}

static double fast_step(struct msm_hyst *m, double x, int *ok)
{
    /* the layout's sizes, checked on every step (a few compares): na, nb >= 1 so the
     * counting's first and last reads exist, and the table and stack fit their arrays */
    if (m->npi < 3)
        goto bad;
    int64_t na = m->pi[0], nb = m->pi[1], cap = m->pi[2];
    if (na < 1 || nb < 1 || cap < 1 || na > COUNT_MAX || nb > COUNT_MAX || cap > COUNT_MAX)
        goto bad;
    int64_t nt = nb + 1;
    int64_t t0 = FAST_HF;
    int64_t off_a = t0 + (na + 1) * nt;
    if ((uint64_t)(off_a + na + nb) > m->npf || (uint64_t)cap > m->nsf ||
        (uint64_t)(FAST_HI + 3 * cap) > m->nsi)
        goto bad;
    const double *pf = m->pf;
    double *sf = m->sf;
    int64_t *si = m->si;
/* entry j of the stack (c, p, s) lives at si[1 + 3j .. 3 + 3j]; j must be in 0..cap-1 */
#define ENTRY_OK(j) ((j) >= 0 && (j) < cap)

    int64_t p = count_le(pf, off_a, na, pf[3], x);
    int64_t s = count_lt(pf, off_a + na, nb, pf[4], x);
    int64_t c = p + s;
    int64_t k = si[0];
    if (!ENTRY_OK(k))
        goto bad;
    int64_t o = FAST_HI + 3 * k;
    double y = sf[k];
    if (c != si[o]) {
        if (c > si[o]) {
            if ((k & 1) == 0) /* top is the maximum of the current rise: extend it */
                k -= 1;
            for (;;) { /* wiping out: drop pairs */
                if (!ENTRY_OK(k) || !ENTRY_OK(k - 1))
                    goto bad;
                if (!(c >= si[FAST_HI + 3 * (k - 1)]))
                    break;
                k -= 2;
            }
            int64_t sm = si[FAST_HI + 3 * k + 2];
            if (sm < 0 || sm > nb)
                goto bad;
            int64_t row = t0 + p * nt;
            y = sf[k] + 2.0 * (pf[row + s] - pf[row + sm]);
        } else {
            if ((k & 1) == 1) /* top is the minimum of the current fall: extend it */
                k -= 1;
            for (;;) {
                if (!ENTRY_OK(k) || !ENTRY_OK(k - 1))
                    goto bad;
                if (!(c <= si[FAST_HI + 3 * (k - 1)]))
                    break;
                k -= 2;
            }
            int64_t pk = si[FAST_HI + 3 * k + 1], sk = si[FAST_HI + 3 * k + 2];
            if (pk < 0 || pk > na || sk < 0 || sk > nb)
                goto bad;
            int64_t row = t0 + pk * nt;
            y = sf[k] - 2.0 * (pf[row + sk] - pf[row + s]);
        }
        k += 1;
        if (!ENTRY_OK(k))
            goto bad;
        o = FAST_HI + 3 * k;
        si[o] = c;
        si[o + 1] = p;
        si[o + 2] = s;
    }
#undef ENTRY_OK
    si[0] = k;
    sf[k] = y;
    return pf[1] + pf[0] * y;
bad:
    *ok = 0;
    return NAN;
}

/* ---- piecewise actuator: _interp_flat, _piecewise_step ---- */
static double interp_flat(const double *pf, int64_t ox, int64_t oy, int64_t n, double x)
{
    int case_ = 2;
    int64_t j;
    if (x <= pf[ox]) {
        j = 1;
        case_ = 0;
    } else if (x >= pf[ox + n - 1]) {
        j = n - 1;
        case_ = 1;
    } else {
        /* ends by j = n - 1 at the latest: there pf[ox + j] < x is false */
        j = 1;
        while (pf[ox + j] < x)
            j += 1;
    }
    double x0 = pf[ox + j - 1];
    double x1 = pf[ox + j];
    double y0 = pf[oy + j - 1];
    double y1 = pf[oy + j];
    double y;
    if (case_ == 0)
        y = y0;
    else if (case_ == 1)
        y = y1;
    else
        y = y0 + (y1 - y0) * (x - x0) / (x1 - x0);
    return y;
}

static double piecewise_step(struct msm_hyst *m, double x, int *ok)
{
    if (m->npi < 2 || m->nsf < 1)
        goto bad;
    int64_t nr = m->pi[0], nd = m->pi[1];
    if (nr < 2 || nd < 2 || nr > COUNT_MAX || nd > COUNT_MAX ||
        (uint64_t)(2 * nr + 2 * nd) > m->npf)
        goto bad;
    double rise = interp_flat(m->pf, 0, nr, nr, x);
    int64_t o = 2 * nr;
    double fall = interp_flat(m->pf, o, o + nd, nd, x);
    double t = MAX2(rise, m->sf[0]);
    double y = MIN2(fall, t);
    m->sf[0] = y;
    return y;
bad:
    *ok = 0;
    return NAN;
}

/* ---- Krasnosel'skii-Pokrovskii: kp_operator_step, _kp_step ---- */
static double kp_operator_step(double alpha, double beta, double width, double g, double x)
{
    double rup, rdown;
    if (width > 0.0) {
        double a = 1.0 + 2.0 * (x - alpha) / width;
        double b = -1.0 + 2.0 * (x - beta) / width;
        double ta = MAX2(-1.0, a), tb = MAX2(-1.0, b);
        rup = MIN2(1.0, ta);
        rdown = MIN2(1.0, tb);
    } else {
        rup = x >= alpha ? 1.0 : -1.0;
        rdown = x <= beta ? -1.0 : 1.0;
    }
    double t = MAX2(rup, g);
    return MIN2(rdown, t);
}

static double kp_step(struct msm_hyst *m, double x, int *ok)
{
    if (m->npi < 1 || m->pi[0] < 0 || m->pi[0] > COUNT_MAX)
        goto bad;
    int64_t n = m->pi[0];
    if ((uint64_t)n > m->nsf || 1 + 4 * (uint64_t)n > m->npf)
        goto bad;
    const double *pf = m->pf;
    double acc = pf[0];
    for (int64_t i = 0; i < n; i++) {
        double g = kp_operator_step(pf[1 + i], pf[1 + n + i], pf[1 + 3 * n + i], m->sf[i], x);
        m->sf[i] = g;
        acc += pf[1 + 2 * n + i] * g;
    }
    return acc;
bad:
    *ok = 0;
    return NAN;
}

double msm_hyst_step(struct msm_hyst *m, double u, int *ok)
{
    switch (m->kind) {
    case MSM_KIND_FAST:
        return fast_step(m, u, ok);
    case MSM_KIND_RELAY:
        return relay_step(m, u, ok);
    case MSM_KIND_PIECEWISE:
        return piecewise_step(m, u, ok);
    case MSM_KIND_KP:
        return kp_step(m, u, ok);
    default:
        return NAN; /* hyst_step's unknown kind: NaN (not an index fault) */
    }
}
