/* modarm's native arm kernel: an arm's energy assembled from its compiled pieces, and
 * the damped Newton iteration of modarm/physics/newton.py, in C.
 *
 * The pieces are the CasADi-generated functions modarm already compiles (each piece's
 * shared object, called through CasADi's C API); this file only does what Python did
 * around them: the gather of every piece's coordinates, the calls, the contact gates,
 * the scatter of gradients and Hessians, and Newton's direction, step limit and line
 * search.  It is compiled once per machine (modarm/physics/native.py) and takes every
 * arm's index arrays at run time: no arm-specific code is generated.
 *
 * Every operation is the one newton.py and arm.py's Assembly do, in the same order
 * where the order decides a rounding (the scatter's sums); dot products and the energy
 * sum are sequential here, which moves results by a few units in the last place.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "native.h"

/* a field of native.h's lists as a C declaration */
#define FIELD_I(name) int64_t name;
#define FIELD_D(name) double name;
#define FIELD_P(type, name) type name;
#define FIELD_S(type, name) type name;

typedef long long cint; /* casadi_int: checked against each piece's *_casadi_int_size */
typedef int (*casadi_fn)(const double **arg, double **res, cint *iw, double *w, int mem);

/* one compiled call: function, arg, res, iw, w (5 pointers) */
static void call5(void *const *c)
{
    ((casadi_fn)c[0])((const double **)c[1], (double **)c[2], (cint *)c[3], (double *)c[4], 0);
}

/* An assembly (native.h: MODARM_ASM_FIELDS) */
typedef struct { MODARM_ASM_FIELDS(FIELD_I, FIELD_D, FIELD_P, FIELD_S) } asm_t;

static void gather(int64_t n_sel, const int64_t *sel_rows, const int64_t *sel_cols, int64_t n_rest,
                   const int64_t *rest_rows, const double *rest_const, double *acc, int64_t n_terms,
                   const int64_t *slot, const int64_t *cols, const double *coef, const double *x,
                   double *out)
{
    for (int64_t i = 0; i < n_sel; i++)
        out[sel_rows[i]] = x[sel_cols[i]];
    if (n_rest) {
        memset(acc, 0, (size_t)n_rest * sizeof(double));
        for (int64_t j = 0; j < n_terms; j++)
            acc[slot[j]] += coef[j] * x[cols[j]];
        for (int64_t i = 0; i < n_rest; i++)
            out[rest_rows[i]] = rest_const[i] + acc[i];
    }
}

/* the pairs' contact energy, its gradient and Hessian added into a->G, a->H */
static double pairs(asm_t *a, const double *x)
{
    a->n_pair_active = 0;
    if (!a->n_pairs || !(a->contact[1] > 0))
        return 0.0;
    gather(a->pz_n_sel, a->pz_sel_rows, a->pz_sel_cols, a->pz_n_rest, a->pz_rest_rows,
           a->pz_rest_const, a->pz_rest_acc, a->pz_n_terms, a->pz_term_slot, a->pz_term_cols,
           a->pz_term_coef, x, a->Z);
    call5(a->dist_call);
    const double dc = a->contact[0], kc = a->contact[1];
    double U = 0.0;
    for (int64_t j = 0; j < a->n_pairs; j++) {
        if (!(a->D[j] < dc))
            continue;
        a->pair_active[a->n_pair_active++] = j;
        memcpy(a->pz, a->Z + 12 * j, 12 * sizeof(double));
        a->pp[0] = a->lengths[2 * j];
        a->pp[1] = a->lengths[2 * j + 1];
        a->pp[2] = dc;
        a->pp[3] = kc;
        call5(a->pair_call);
        U += *a->pU;
        for (int64_t e = a->pg_seg[j]; e < a->pg_seg[j + 1]; e++)
            a->G[a->pg_to[e]] += a->pg[a->pg_from[e]] * a->pg_w[e];
        for (int64_t e = a->ph_seg[j]; e < a->ph_seg[j + 1]; e++)
            a->H[a->ph_to[e]] += a->pH[a->ph_from[e]] * a->ph_w[e];
    }
    return U;
}

static void scatter(const asm_t *a, int64_t seg)
{
    for (int64_t e = a->g_seg[seg]; e < a->g_seg[seg + 1]; e++)
        a->G[a->g_to[e]] += a->G_pieces[a->g_from[e]] * a->g_w[e];
    for (int64_t e = a->h_seg[seg]; e < a->h_seg[seg + 1]; e++)
        a->H[a->h_to[e]] += a->H_pieces[a->h_from[e]] * a->h_w[e];
}

/* (U, G, H) at x into a->U, a->G, a->H. */
int modarm_asm_eval(asm_t *a, const double *x)
{
    int64_t n = a->n;
    gather(a->n_sel, a->sel_rows, a->sel_cols, a->n_rest, a->rest_rows, a->rest_const,
           a->rest_acc, a->n_terms, a->term_slot, a->term_cols, a->term_coef, x, a->Q);
    for (int64_t k = 0; k < a->n_calls; k++)
        call5(a->calls + 5 * k);
    for (int64_t k = 0; k < a->n_gate_calls; k++)
        call5(a->gate_calls + 5 * k);
    a->n_active = 0;
    for (int64_t j = 0; j < a->n_gated; j++) {
        if (*a->gated_value[j] > 0) {
            call5(a->gated_calls + 5 * j);
            a->active[a->n_active++] = j;
        } else {
            a->U_pieces[a->gated_piece[j]] = 0.0; /* exactly zero here */
        }
    }
    double U = 0.0;
    for (int64_t k = 0; k < a->n_pieces; k++)
        U += a->U_pieces[k];
    *a->U = U;
    memset(a->G, 0, (size_t)n * sizeof(double));
    if (a->n_hpat < 0)
        memset(a->H, 0, (size_t)(n * n) * sizeof(double));
    else
        for (int64_t e = 0; e < a->n_hpat; e++)
            a->H[a->hpat[e]] = 0.0;
    scatter(a, 0);
    for (int64_t i = 0; i < a->n_active; i++)
        scatter(a, 1 + a->active[i]);
    *a->U = U + pairs(a, x);
    a->evaluations++;
    return 0;
}

/* LAPACK, 32- or 64-bit integers (numpy's OpenBLAS decides) */
typedef void (*gesv32_t)(const int32_t *, const int32_t *, double *, const int32_t *, int32_t *,
                         double *, const int32_t *, int32_t *);
typedef void (*gesv64_t)(const int64_t *, const int64_t *, double *, const int64_t *, int64_t *,
                         double *, const int64_t *, int64_t *);
typedef void (*gbsv32_t)(const int32_t *, const int32_t *, const int32_t *, const int32_t *,
                         double *, const int32_t *, int32_t *, double *, const int32_t *, int32_t *);
typedef void (*gbsv64_t)(const int64_t *, const int64_t *, const int64_t *, const int64_t *,
                         double *, const int64_t *, int64_t *, double *, const int64_t *, int64_t *);
typedef void (*posv32_t)(const char *, const int32_t *, const int32_t *, double *, const int32_t *,
                         double *, const int32_t *, int32_t *, size_t);
typedef void (*posv64_t)(const char *, const int64_t *, const int64_t *, double *, const int64_t *,
                         double *, const int64_t *, int64_t *, size_t);

/* Newton's settings, work space and result (native.h: MODARM_NEWTON_FIELDS) */
typedef struct { MODARM_NEWTON_FIELDS(FIELD_I, FIELD_D, FIELD_P, FIELD_S) } newton_t;

enum { CONVERGED = 0, LINE_SEARCH_FAILED = 1, NO_CONVERGENCE = 2, DIRECTION_IN_PYTHON = 3 };

/* Below this size the factorisations are done here, not by LAPACK: OpenBLAS's dgesv
 * took about four times these loops on a C3 arm's 29 coordinates, most of it in call
 * overhead and level-2 kernels that do not pay at this size. */
#define SMALL_N 64

/* LU with partial pivoting (the first largest |a| of the column, as LAPACK's dgetf2)
 * and the solve of A z = b, A column-major n x n (overwritten), z in b: 0 when a
 * pivot is exactly zero (LAPACK's info > 0). */
static int small_lu_solve(int64_t n, double *A, int64_t *piv, double *b)
{
    for (int64_t j = 0; j < n; j++) {
        double *cj = A + j * n;
        int64_t p = j;
        double big = fabs(cj[j]);
        for (int64_t i = j + 1; i < n; i++) {
            double v = fabs(cj[i]);
            if (v > big) {
                big = v;
                p = i;
            }
        }
        piv[j] = p;
        if (cj[p] == 0.0)
            return 0;
        if (p != j)
            for (int64_t k = 0; k < n; k++) {
                double t = A[k * n + j];
                A[k * n + j] = A[k * n + p];
                A[k * n + p] = t;
            }
        double r = 1.0 / cj[j];
        for (int64_t i = j + 1; i < n; i++)
            cj[i] *= r;
        for (int64_t k = j + 1; k < n; k++) {
            double *ck = A + k * n, f = ck[j];
            if (f != 0.0)
                for (int64_t i = j + 1; i < n; i++)
                    ck[i] -= cj[i] * f;
        }
    }
    for (int64_t j = 0; j < n; j++) {
        int64_t p = piv[j];
        if (p != j) {
            double t = b[j];
            b[j] = b[p];
            b[p] = t;
        }
    }
    for (int64_t j = 0; j < n; j++) {
        double bj = b[j];
        const double *cj = A + j * n;
        for (int64_t i = j + 1; i < n; i++)
            b[i] -= cj[i] * bj;
    }
    for (int64_t j = n - 1; j >= 0; j--) {
        const double *cj = A + j * n;
        b[j] /= cj[j];
        double bj = b[j];
        for (int64_t i = 0; i < j; i++)
            b[i] -= cj[i] * bj;
    }
    return 1;
}

/* Cholesky A = L L^T of the symmetric A (row-major or column-major alike: the lower
 * triangle by rows is read), in place: 0 where a pivot is not > 0 (or NaN), as LAPACK's
 * dpotrf. */
static int small_cholesky(int64_t n, double *A)
{
    for (int64_t j = 0; j < n; j++) {
        double *rj = A + j * n;
        double d = rj[j];
        for (int64_t k = 0; k < j; k++)
            d -= rj[k] * rj[k];
        if (!(d > 0.0))
            return 0;
        d = sqrt(d);
        rj[j] = d;
        for (int64_t i = j + 1; i < n; i++) {
            double *ri = A + i * n;
            double v = ri[j];
            for (int64_t k = 0; k < j; k++)
                v -= ri[k] * rj[k];
            ri[j] = v / d;
        }
    }
    return 1;
}

/* ------------------------------------------------------------------------------------
 * The Hessian's envelope (modarm/physics/engine/banded.py): an order of the coordinates
 * and each row's first column in it, outside which the matrix is zero.  The Cholesky
 * factor has the same envelope, and the loops below are small_cholesky's less the
 * products of zeros: each entry of the factor is the same sequence of operations.
 * ------------------------------------------------------------------------------------ */

/* the first profile of w that holds H (its entries outside the envelope all zero), -1
 * for none (NaN is not zero: a NaN there picks the dense factorisation) */
static int64_t env_choose(const newton_t *w, const double *H)
{
    for (int64_t k = 0; k < w->n_prof; k++) {
        int ok = 1;
        for (int64_t e = w->prof_zero_seg[k]; e < w->prof_zero_seg[k + 1]; e++)
            if (H[w->prof_zero[e]] != 0.0) {
                ok = 0;
                break;
            }
        if (ok)
            return k;
    }
    return -1;
}

/* w->A (row-major) = (H * scale)[perm][perm] on profile k's envelope, less shift on the
 * diagonal */
static void env_load(newton_t *w, int64_t k, int64_t n, const double *H, const double *scale,
                     double shift)
{
    const int64_t *perm = w->prof_perm + k * n, *first = w->prof_first + k * n;
    for (int64_t i = 0; i < n; i++) {
        const int64_t pi = perm[i] * n;
        double *ri = w->A + i * n;
        for (int64_t j = first[i]; j <= i; j++) {
            const int64_t e = pi + perm[j];
            ri[j] = H[e] * scale[e];
        }
        ri[i] -= shift;
    }
}

/* Cholesky of the envelope of A in place, row by row: 0 where a pivot is not > 0 (or
 * NaN), as small_cholesky (whose entries it computes by the same operations) */
static int env_cholesky(int64_t n, const int64_t *first, double *A)
{
    for (int64_t i = 0; i < n; i++) {
        double *ri = A + i * n;
        const int64_t fi = first[i];
        for (int64_t j = fi; j < i; j++) {
            const double *rj = A + j * n;
            const int64_t f = fi > first[j] ? fi : first[j];
            double v = ri[j];
            for (int64_t k = f; k < j; k++)
                v -= ri[k] * rj[k];
            ri[j] = v / rj[j];
        }
        double d = ri[i];
        for (int64_t k = fi; k < i; k++)
            d -= ri[k] * ri[k];
        if (!(d > 0.0))
            return 0;
        ri[i] = sqrt(d);
    }
    return 1;
}

/* x = A^-1 b by profile k's factor in w->A (x and b may be the same array) */
static void env_solve(newton_t *w, int64_t k, int64_t n, const double *b, double *x)
{
    const int64_t *perm = w->prof_perm + k * n, *first = w->prof_first + k * n;
    double *y = w->pv;
    for (int64_t i = 0; i < n; i++) {
        const double *ri = w->A + i * n;
        double v = b[perm[i]];
        for (int64_t j = first[i]; j < i; j++)
            v -= ri[j] * y[j];
        y[i] = v / ri[i];
    }
    for (int64_t i = n - 1; i >= 0; i--) {
        const double *ri = w->A + i * n;
        double yi = y[i] / ri[i];
        y[i] = yi;
        for (int64_t j = first[i]; j < i; j++)
            y[j] -= ri[j] * yi;
    }
    for (int64_t i = 0; i < n; i++)
        x[perm[i]] = y[i];
}

static int solve_lu(newton_t *w, int64_t n)
{
    /* A z = gs with A = Hs copied column-major (as numpy's solve passes it) */
    if (n < SMALL_N)
        return small_lu_solve(n, w->A, (int64_t *)w->ipiv, w->dz);
    if (w->lapack64) {
        int64_t nn = n, one = 1, info = 0;
        ((gesv64_t)w->gesv)(&nn, &one, w->A, &nn, (int64_t *)w->ipiv, w->dz, &nn, &info);
        return info == 0;
    }
    int32_t nn = (int32_t)n, one = 1, info = 0;
    ((gesv32_t)w->gesv)(&nn, &one, w->A, &nn, (int32_t *)w->ipiv, w->dz, &nn, &info);
    return info == 0;
}

static int solve_cholesky(newton_t *w, int64_t n)
{
    if (w->lapack64) {
        int64_t nn = n, one = 1, info = 0;
        ((posv64_t)w->posv)("L", &nn, &one, w->A, &nn, w->dz, &nn, &info, 1);
        return info == 0;
    }
    int32_t nn = (int32_t)n, one = 1, info = 0;
    ((posv32_t)w->posv)("L", &nn, &one, w->A, &nn, w->dz, &nn, &info, 1);
    return info == 0;
}

/* A z = gs by LAPACK's band LU (dgbsv) on profile k's band, A = (H * ss) permuted
 * (P A P^T)(P z) = P gs, z into w->dz: the LU solve of an indefinite H on a long arm's
 * envelope in n.kd^2 instead of the dense n^3.  The band holds the envelope (the profile
 * holds H: zero outside it) and its mirror; banded.py's Envelope.lu_solve builds the
 * same storage for the Python engine.  0 where a pivot is exactly zero. */
static int band_lu(newton_t *w, int64_t k, int64_t n)
{
    const int64_t *perm = w->prof_perm + k * n, *first = w->prof_first + k * n;
    const int64_t kd = w->prof_kd[k], ld = 3 * kd + 1;
    double *AB = w->AB;
    memset(AB, 0, (size_t)(ld * n) * sizeof(double));
    for (int64_t i = 0; i < n; i++) {
        const int64_t pi = perm[i];
        for (int64_t j = first[i]; j <= i; j++) {
            const int64_t pj = perm[j], lo = pi * n + pj, up = pj * n + pi;
            AB[2 * kd + i - j + j * ld] = w->H[lo] * w->ss[lo];   /* row i, column j */
            AB[2 * kd + j - i + i * ld] = w->H[up] * w->ss[up];   /* row j, column i */
        }
        w->pv[i] = w->gs[pi];
    }
    int ok;
    if (w->lapack64) {
        int64_t nn = n, kk = kd, one = 1, ldab = ld, info = 0;
        ((gbsv64_t)w->gbsv)(&nn, &kk, &kk, &one, AB, &ldab, (int64_t *)w->ipiv, w->pv, &nn, &info);
        ok = info == 0;
    } else {
        int32_t nn = (int32_t)n, kk = (int32_t)kd, one = 1, ldab = (int32_t)ld, info = 0;
        ((gbsv32_t)w->gbsv)(&nn, &kk, &kk, &one, AB, &ldab, (int32_t *)w->ipiv, w->pv, &nn, &info);
        ok = info == 0;
    }
    if (!ok)
        return 0;
    for (int64_t i = 0; i < n; i++)
        w->dz[perm[i]] = w->pv[i];
    return 1;
}

/* The scaled Newton direction into w->dz; 0 when newton.py must choose it (H singular
 * or indefinite: its eigen-shifted direction). */
static int direction(newton_t *w, int64_t n)
{
    int ok = 0;
    int64_t prof = env_choose(w, w->H);
    w->prof_used = prof;
    if (prof >= 0) {
        env_load(w, prof, n, w->H, w->ss, 0.0);
        if (env_cholesky(n, w->prof_first + prof * n, w->A)) {
            env_solve(w, prof, n, w->gs, w->dz);
            ok = 1;
        }
    } else if (w->posv && n >= w->chol_min) {
        memcpy(w->A, w->H, (size_t)(n * n) * sizeof(double));   /* Hs, symmetric */
        for (int64_t i = 0; i < n * n; i++)
            w->A[i] *= w->ss[i];
        memcpy(w->dz, w->gs, (size_t)n * sizeof(double));
        ok = solve_cholesky(w, n);
    }
    if (!ok && prof >= 0 && w->gbsv) {
        if (!band_lu(w, prof, n))
            return 0;
    } else if (!ok) {
        for (int64_t i = 0; i < n; i++)
            for (int64_t j = 0; j < n; j++)
                w->A[j * n + i] = w->H[i * n + j] * w->ss[i * n + j];
        memcpy(w->dz, w->gs, (size_t)n * sizeof(double));
        if (!solve_lu(w, n))
            return 0;
    }
    double slope = 0.0;
    for (int64_t i = 0; i < n; i++) {
        w->dz[i] = -w->dz[i];
        slope += w->gs[i] * w->dz[i];
    }
    if (!(slope < 0))                /* false for NaN too */
        return 0;
    double big = 0.0;
    for (int64_t i = 0; i < n; i++) {
        double v = fabs(w->dz[i]);
        if (v > big || v != v)
            big = v;
    }
    if (big > w->step_limit) {
        double f = w->step_limit / big;
        for (int64_t i = 0; i < n; i++)
            w->dz[i] *= f;
    }
    return 1;
}

/* newton.py's _shorter */
static double shorter(double t, double U, double Ut, double slope)
{
    double curv = Ut - U - slope * t;
    if (!(curv > 0) || !isfinite(curv))
        return 0.5 * t;
    double v = -0.5 * slope * t * t / curv;
    if (!(v >= 0.1 * t))
        v = 0.1 * t;
    if (v > 0.5 * t)
        v = 0.5 * t;
    return v;
}

typedef void (*potrf32_t)(const char *, const int32_t *, double *, const int32_t *, int32_t *, size_t);
typedef void (*potrf64_t)(const char *, const int64_t *, double *, const int64_t *, int64_t *, size_t);

static int64_t positive_definite(newton_t *w, int64_t n)
{
    double big = 0.0;
    int64_t prof = env_choose(w, w->H);
    w->prof_used = prof;
    if (prof >= 0) {
        for (int64_t i = 0; i < n; i++) {
            double v = fabs(w->H[i * n + i] * w->ss_l2[i * n + i]);
            if (v > big)             /* NaN skipped, as below */
                big = v;
        }
        double eps = w->pd_tol * (big > 1.0 ? big : 1.0);
        env_load(w, prof, n, w->H, w->ss_l2, eps);
        int ok = env_cholesky(n, w->prof_first + prof * n, w->A);
        for (int64_t i = 0; ok && i < n; i++)
            if (!isfinite(w->A[i * n + i]))
                ok = 0;
        return ok;
    }
    for (int64_t i = 0; i < n * n; i++)
        w->A[i] = w->H[i] * w->ss_l2[i];
    for (int64_t i = 0; i < n; i++) {
        double v = fabs(w->A[i * n + i]);
        if (v > big)                 /* NaN: skipped, as numpy's max would not be; the
                                      * factor of a NaN entry is NaN: not finite below */
            big = v;
    }
    double eps = w->pd_tol * (big > 1.0 ? big : 1.0);
    for (int64_t i = 0; i < n; i++)
        w->A[i * n + i] -= eps;
    int ok;
    if (n < SMALL_N) {
        ok = small_cholesky(n, w->A);
    } else if (w->lapack64) {
        int64_t nn = n, info = 0;
        ((potrf64_t)w->potrf)("L", &nn, w->A, &nn, &info, 1);
        ok = info == 0;
    } else {
        int32_t nn = (int32_t)n, info = 0;
        ((potrf32_t)w->potrf)("L", &nn, w->A, &nn, &info, 1);
        ok = info == 0;
    }
    for (int64_t i = 0; ok && i < n; i++)
        if (!isfinite(w->A[i * n + i]))
            ok = 0;
    return ok;
}

/* The two factorisations on their own, of w->H (n x n) and w->gs: the stability test
 * (with w->ss_l2) and the scaled Newton direction (with w->ss) into w->dz, 0 where
 * newton.py chooses it (tests/test_banded.py holds them to the Python engine's). */
int64_t modarm_positive_definite(newton_t *w, int64_t n)
{
    return positive_definite(w, n);
}

int64_t modarm_direction(newton_t *w, int64_t n)
{
    return direction(w, n);
}

static double gmax_of(const newton_t *w, int64_t n)
{
    double m = 0.0;
    for (int64_t i = 0; i < n; i++) {
        double v = fabs(w->g[i] * w->s[i]);
        if (v > m || v != v)         /* a NaN stays, as in numpy's max */
            m = v;
        if (m != m)
            break;
    }
    return m;
}

/* dst = src on the entries of H the assembly writes (dst zero elsewhere already) */
static void copy_h(const asm_t *a, double *dst, const double *src)
{
    if (a->n_hpat < 0) {
        memcpy(dst, src, (size_t)(a->n * a->n) * sizeof(double));
        return;
    }
    for (int64_t e = 0; e < a->n_hpat; e++)
        dst[a->hpat[e]] = src[a->hpat[e]];
}

/* newton.py's _newton from w->x: the result in w->x, U, g, H, code, iterations, gmax.
 * DIRECTION_IN_PYTHON: newton.py continues from that state after ``iterations``. */
int modarm_newton(asm_t *a, newton_t *w)
{
    int64_t n = a->n;
    w->pd = -1;
    size_t vec = (size_t)n * sizeof(double);
    modarm_asm_eval(a, w->x);
    *w->U = *a->U;
    memcpy(w->g, a->G, vec);
    copy_h(a, w->H, a->H);
    for (int64_t it = 1; it <= w->max_iter; it++) {
        w->gmax = gmax_of(w, n);
        if (w->gmax < w->stop) {
            w->code = CONVERGED;
            w->iterations = it - 1;
            w->pd = (w->ss_l2 && w->potrf) ? positive_definite(w, n) : -1;
            return 0;
        }
        for (int64_t i = 0; i < n; i++)
            w->gs[i] = w->g[i] * w->s[i];
        if (!direction(w, n)) {
            w->code = DIRECTION_IN_PYTHON;
            w->iterations = it - 1;
            return 0;
        }
        double slope = 0.0, U = *w->U;
        for (int64_t i = 0; i < n; i++) {
            w->dx[i] = w->dz[i] * w->s[i];
            slope += w->g[i] * w->dx[i];
        }
        double slack = 1e-12 * (fabs(U) > 1.0 ? fabs(U) : 1.0);
        double t = 1.0;
        int accepted = 0;
        for (int ls = 0; ls < 30; ls++) {
            for (int64_t i = 0; i < n; i++)
                w->xt[i] = w->x[i] + t * w->dx[i];
            for (int64_t k = 0; k < w->n_dirs; k++) {
                double *v0 = w->xt + w->dirs[3 * k], *v1 = w->xt + w->dirs[3 * k + 1],
                       *v2 = w->xt + w->dirs[3 * k + 2];
                double norm = sqrt(*v0 * *v0 + *v1 * *v1 + *v2 * *v2);
                *v0 /= norm;
                *v1 /= norm;
                *v2 /= norm;
            }
            modarm_asm_eval(a, w->xt);
            double Ut = *a->U;
            if (Ut <= U + 1e-4 * t * slope + slack) {   /* false for NaN too */
                accepted = 1;
                break;
            }
            t = shorter(t, U, Ut, slope);
        }
        if (!accepted) {
            w->code = LINE_SEARCH_FAILED;
            w->iterations = it;
            return 0;
        }
        memcpy(w->x, w->xt, vec);
        *w->U = *a->U;
        memcpy(w->g, a->G, vec);
        copy_h(a, w->H, a->H);
    }
    w->gmax = gmax_of(w, n);
    w->code = NO_CONVERGENCE;
    w->iterations = w->max_iter;
    return 0;
}

/* ------------------------------------------------------------------------------------
 * A simulator tick's first attempt (modarm/arm/statics.py: _follow): the secant guess
 * from the last two or three states (secant_guess), Newton's iteration from it, and at a
 * converged answer the continuation's jump test and the admissibility test, with the
 * scaled Hessian the verification keeps.  The same arithmetic as the Python, but for the
 * dot products' summation order (the guess moves by a few units in the last place).
 * ------------------------------------------------------------------------------------ */
/* native.h: MODARM_FOLLOW_FIELDS */
typedef struct { MODARM_FOLLOW_FIELDS(FIELD_I, FIELD_D, FIELD_P, FIELD_S) } follow_t;

static int64_t secant(const follow_t *f, int64_t n, const double *s, double *out)
{
    if (f->hist < 1)
        return 0;
    int64_t m = f->np;
    const double *p0 = f->p0, *p1 = f->p1, *p2 = f->p2, *tg = f->target;
    double n0 = 0.0, dd0 = 0.0, dd = 0.0;
    for (int64_t i = 0; i < m; i++) {
        double d0 = p0[i] - p1[i], delta = tg[i] - p0[i];
        n0 += d0 * d0;
        dd0 += delta * d0;
        dd += delta * delta;
    }
    if (n0 == 0.0)
        return 0;
    double ratio = dd0 / n0;
    double den = sqrt(n0 * dd);
    double cosine = dd0 / (den != 0.0 ? den : 1.0);
    if (cosine < 0.99 || !(0.0 < ratio && ratio < 2.0))
        return 0;
    const double *x0 = f->x0, *x1 = f->x1, *x2 = f->x2;
    double *lin = f->lin;
    for (int64_t i = 0; i < n; i++)
        lin[i] = x0[i] + ratio * (x0[i] - x1[i]);
    if (f->hist < 2) {
        memcpy(out, lin, (size_t)n * sizeof(double));
        return 1;
    }
    double ed0 = 0.0, ee = 0.0;
    for (int64_t i = 0; i < m; i++) {
        double e = p2[i] - p0[i];
        ed0 += e * (p0[i] - p1[i]);
        ee += e * e;
    }
    double s2 = ed0 / n0, oo = 0.0;
    for (int64_t i = 0; i < m; i++) {
        double off = (p2[i] - p0[i]) - s2 * (p0[i] - p1[i]);
        oo += off * off;
    }
    if (!(s2 < -1.0 - 1e-9) || oo > 1e-4 * ee) {
        memcpy(out, lin, (size_t)n * sizeof(double));
        return 1;
    }
    double s1 = ratio;
    double cb = (s1 + 1.0) * s1 / ((s2 + 1.0) * s2);
    double cp = (s1 - s2) * s1 / ((-1.0 - s2) * -1.0);
    double cs = (s1 - s2) * (s1 + 1.0) / (-s2 * 1.0);
    double big = 0.0;
    for (int64_t i = 0; i < n; i++) {
        double q = cb * x2[i] + cp * x1[i] + cs * x0[i];
        double v = fabs((q - lin[i]) / s[i]);
        out[i] = q;
        if (v > big || v != v)
            big = v;
    }
    if (big < f->agreement)
        return 2;
    memcpy(out, lin, (size_t)n * sizeof(double));
    return 1;
}

int modarm_follow_first(asm_t *a, newton_t *w, follow_t *f)
{
    int64_t n = a->n;
    f->guess = secant(f, n, w->s, w->x);
    if (!f->guess)
        memcpy(w->x, f->x0, (size_t)n * sizeof(double));
    memcpy(f->xg, w->x, (size_t)n * sizeof(double));
    modarm_newton(a, w);
    f->jump = NAN;
    f->admissible = 0;
    if (w->code != CONVERGED)
        return 0;
    double big = 0.0;
    for (int64_t i = 0; i < n; i++) {
        double v = fabs(w->x[i] - f->x0[i]) / w->s[i];
        if (v > big || v != v)
            big = v;
    }
    f->jump = big;
    int64_t ok = 1;
    for (int64_t k = 0; k < f->n_pos; k++)
        if (!(w->x[f->pos[k]] > 0.0))
            ok = 0;
    f->admissible = ok;
    if (w->ss_l2 && a->n_hpat < 0)
        for (int64_t i = 0; i < n * n; i++)
            f->Hs[i] = w->H[i] * w->ss_l2[i];
    else if (w->ss_l2)              /* f->Hs zero elsewhere already */
        for (int64_t e = 0; e < a->n_hpat; e++)
            f->Hs[a->hpat[e]] = w->H[a->hpat[e]] * w->ss_l2[a->hpat[e]];
    return 0;
}

/* ------------------------------------------------------------------------------------
 * One step of modarm/physics/dynamics.py's variational midpoint integrator
 * (VariationalIntegrator.step): the residual, Newton's matrix with its kinetic and
 * damping parts made once at the predictor, the LU solve, the step limit and the
 * backtracking on the residual, and the new momentum.
 * ------------------------------------------------------------------------------------ */
typedef void (*gemm32_t)(const char *, const char *, const int32_t *, const int32_t *,
                         const int32_t *, const double *, const double *, const int32_t *,
                         const double *, const int32_t *, const double *, double *,
                         const int32_t *, size_t, size_t);
typedef void (*gemm64_t)(const char *, const char *, const int64_t *, const int64_t *,
                         const int64_t *, const double *, const double *, const int64_t *,
                         const double *, const int64_t *, const double *, double *,
                         const int64_t *, size_t, size_t);

/* the geometry at one configuration: vertices, their Jacobian transposed (n x nv,
 * row-major: the compiled call's column-major J), lengths, their Jacobian transposed */
typedef struct { MODARM_DYN_PARTS_FIELDS(FIELD_I, FIELD_D, FIELD_P, FIELD_S) } dyn_parts_t;

/* native.h: MODARM_DYN_FIELDS */
typedef struct { MODARM_DYN_FIELDS(FIELD_I, FIELD_D, FIELD_P, FIELD_S) } dyn_t;

static void gemm_tn(const dyn_t *d, int64_t m, int64_t n, int64_t k, double alpha,
                    const double *A, int64_t lda, const double *B, int64_t ldb, double beta,
                    double *C, int64_t ldc)
{   /* C (m x n, column-major) = alpha A^T B + beta C, A (k x m), B (k x n) column-major */
    if (d->lapack64) {
        int64_t mm = m, nn = n, kk = k, la = lda, lb = ldb, lc = ldc;
        ((gemm64_t)d->gemm)("T", "N", &mm, &nn, &kk, &alpha, A, &la, B, &lb, &beta, C, &lc, 1, 1);
    } else {
        int32_t mm = (int32_t)m, nn = (int32_t)n, kk = (int32_t)k, la = (int32_t)lda,
                lb = (int32_t)ldb, lc = (int32_t)ldc;
        ((gemm32_t)d->gemm)("T", "N", &mm, &nn, &kk, &alpha, A, &la, B, &lb, &beta, C, &lc, 1, 1);
    }
}

/* y (nv) = M_v v: M_v = M_s (x) I_3 */
static void times_mass(const dyn_t *d, const double *v, double *y)
{
    memset(y, 0, (size_t)d->nv * sizeof(double));
    for (int64_t e = 0; e < d->ms_nnz; e++) {
        const double w = d->ms_val[e];
        const int64_t r = 3 * d->ms_row[e], c = 3 * d->ms_col[e];
        y[r] += w * v[c];
        y[r + 1] += w * v[c + 1];
        y[r + 2] += w * v[c + 2];
    }
}

/* the residual at x1 into R, the parts into P */
static void dyn_residual(asm_t *a, dyn_t *d, const double *x1, double *R, dyn_parts_t *P)
{
    const int64_t n = d->n, nv = d->nv, ne = d->ne;
    const double h = d->h;
    memcpy(d->geo_x, x1, (size_t)n * sizeof(double));
    call5(d->geo_call);
    memcpy(P->V, d->geo_V, (size_t)nv * sizeof(double));
    memcpy(P->JT, d->geo_J, (size_t)(nv * n) * sizeof(double));
    memcpy(P->l, d->geo_l, (size_t)ne * sizeof(double));
    memcpy(P->JlT, d->geo_Jl, (size_t)(ne * n) * sizeof(double));
    for (int64_t i = 0; i < n; i++)
        d->xm[i] = 0.5 * (d->x0[i] + x1[i]);
    modarm_asm_eval(a, d->xm);
    memcpy(P->g, a->G, (size_t)n * sizeof(double));
    memcpy(P->H, a->H, (size_t)(n * n) * sizeof(double));
    for (int64_t j = 0; j < nv; j++)
        d->dV[j] = P->V[j] - d->V0[j];
    for (int64_t k = 0; k < n; k++) {
        const double *row = d->A0 + k * nv;
        double acc = 0.0;
        for (int64_t j = 0; j < nv; j++)
            acc += row[j] * d->dV[j];
        R[k] = d->mu0[k] - acc / h - 0.5 * h * P->g[k];
    }
    if (d->damped) {
        for (int64_t e = 0; e < ne; e++)
            d->cl[e] = d->c[e] * ((P->l[e] - d->l0[e]) / h);
        for (int64_t k = 0; k < n; k++) {
            const double *r0 = d->Jl0T + k * ne, *r1 = P->JlT + k * ne;
            double a0 = 0.0, a1 = 0.0;
            for (int64_t e = 0; e < ne; e++) {
                a0 += r0[e] * d->cl[e];
                a1 += r1[e] * d->cl[e];
            }
            P->imp[k] = 0.5 * (a0 + a1);
            R[k] -= 0.5 * h * P->imp[k];
        }
    }
    d->evaluations++;
}

static double dyn_err(const dyn_t *d, const double *R)
{
    double m = 0.0;
    for (int64_t i = 0; i < d->n; i++) {
        double v = fabs(d->s[i] * R[i]);
        if (v > m || v != v)         /* a NaN stays, as in numpy's max */
            m = v;
        if (m != m)
            break;
    }
    return m / (d->h * d->L);
}

enum { DYN_OK = 0, DYN_SINGULAR = 1, DYN_NO_CONVERGENCE = 2 };

int modarm_dyn_step(asm_t *a, dyn_t *d)
{
    const int64_t n = d->n, nv = d->nv, ne = d->ne;
    const double h = d->h;
    /* A0 = J0^T M_v (n x nv, row-major): row k is M_v times J0's column k */
    for (int64_t k = 0; k < n; k++)
        times_mass(d, d->J0T + k * nv, d->A0 + k * nv);
    dyn_parts_t *cur = &d->pa, *tri = &d->pb;
    dyn_residual(a, d, d->x1, d->R, cur);
    double err = dyn_err(d, d->R);
    int have_K0 = 0;
    int64_t it;
    d->code = DYN_NO_CONVERGENCE;
    for (it = 1; it <= d->max_iter; it++) {
        if (err < d->tol) {
            d->code = DYN_OK;
            break;
        }
        if (!have_K0) {
            /* K0 = -(A0 J1) / h, column-major: A0's memory is A0^T (nv x n), J1's is J1 */
            gemm_tn(d, n, n, nv, -1.0 / h, d->A0, nv, cur->JT, nv, 0.0, d->K0, n);
            if (d->damped) {
                for (int64_t k = 0; k < n; k++)
                    for (int64_t e = 0; e < ne; e++) {
                        d->S[k * ne + e] = 0.5 * (d->Jl0T[k * ne + e] + cur->JlT[k * ne + e]);
                        d->W[k * ne + e] = d->c[e] * cur->JlT[k * ne + e];
                    }
                gemm_tn(d, n, n, ne, -0.5, d->S, ne, d->W, ne, 1.0, d->K0, n);
            }
            have_K0 = 1;
        }
        for (int64_t i = 0; i < n * n; i++)     /* H symmetric: either layout */
            d->K[i] = d->K0[i] - 0.25 * h * cur->H[i];
        for (int64_t i = 0; i < n; i++)
            d->dx[i] = -d->R[i];
        int ok;
        if (n < SMALL_N) {
            ok = small_lu_solve(n, d->K, (int64_t *)d->ipiv, d->dx);
        } else if (d->lapack64) {
            int64_t nn = n, one = 1, info = 0;
            ((gesv64_t)d->gesv)(&nn, &one, d->K, &nn, (int64_t *)d->ipiv, d->dx, &nn, &info);
            ok = info == 0;
        } else {
            int32_t nn = (int32_t)n, one = 1, info = 0;
            ((gesv32_t)d->gesv)(&nn, &one, d->K, &nn, (int32_t *)d->ipiv, d->dx, &nn, &info);
            ok = info == 0;
        }
        double big = 0.0;
        for (int64_t i = 0; i < n; i++) {
            if (!isfinite(d->dx[i]))
                ok = 0;
            double v = fabs(d->dx[i] / d->s[i]);
            if (v > big)
                big = v;
        }
        if (!ok) {
            d->code = DYN_SINGULAR;
            break;
        }
        if (big > 0.1)
            for (int64_t i = 0; i < n; i++)
                d->dx[i] *= 0.1 / big;
        double t = 1.0, err_t = err;
        for (int ls = 0; ls < 12; ls++) {
            for (int64_t i = 0; i < n; i++)
                d->xt[i] = d->x1[i] + t * d->dx[i];
            dyn_residual(a, d, d->xt, d->Rt, tri);
            err_t = dyn_err(d, d->Rt);
            if (err_t < (1.0 - 1e-4 * t) * err || err_t < d->tol)
                break;
            t *= 0.5;
        }
        for (int64_t i = 0; i < n; i++)
            d->x1[i] = d->x1[i] + t * d->dx[i];
        memcpy(d->R, d->Rt, (size_t)n * sizeof(double));
        dyn_parts_t *sw = cur;
        cur = tri;
        tri = sw;
        err = err_t;
    }
    d->err = err;
    d->iterations = it;
    if (d->code != DYN_OK)
        return 0;
    /* mu1 = J1^T M_v (V1 - V0) / h - h/2 g - h/2 imp */
    for (int64_t j = 0; j < nv; j++)
        d->dV[j] = cur->V[j] - d->V0[j];
    times_mass(d, d->dV, d->xt);            /* xt is nv long too (see native.py) */
    for (int64_t k = 0; k < n; k++) {
        const double *row = cur->JT + k * nv;
        double acc = 0.0;
        for (int64_t j = 0; j < nv; j++)
            acc += row[j] * d->xt[j];
        d->mu1[k] = acc / h - 0.5 * h * cur->g[k];
        if (d->damped)
            d->mu1[k] -= 0.5 * h * cur->imp[k];
    }
    memcpy(d->out.V, cur->V, (size_t)nv * sizeof(double));
    memcpy(d->out.JT, cur->JT, (size_t)(nv * n) * sizeof(double));
    memcpy(d->out.l, cur->l, (size_t)ne * sizeof(double));
    memcpy(d->out.JlT, cur->JlT, (size_t)(ne * n) * sizeof(double));
    memcpy(d->out.g, cur->g, (size_t)n * sizeof(double));
    return 0;
}


/* ------------------------------------------------------------------------------------
 * Each struct's layout, from the same lists: native.py checks its ctypes mirrors against
 * it when it loads the kernel.  modarm_layout(k, out, cap) writes struct k's size and
 * then each field's offset (at most cap numbers) and returns how many it wrote; -1 for
 * a k past the last struct.
 * ------------------------------------------------------------------------------------ */
#define LAYOUT_OFFSET_I(name) if (w < cap) out[w] = (int64_t)offsetof(T, name); w++;
#define LAYOUT_OFFSET_D(name) LAYOUT_OFFSET_I(name)
#define LAYOUT_OFFSET_P(type, name) LAYOUT_OFFSET_I(name)
#define LAYOUT_OFFSET_S(type, name) LAYOUT_OFFSET_I(name)
#define LAYOUT_CASE(type, list)                                                         \
    if (k == index) {                                                                  \
        typedef type T;                                                                \
        if (w < cap) out[w] = (int64_t)sizeof(T);                                      \
        w++;                                                                           \
        list(LAYOUT_OFFSET_I, LAYOUT_OFFSET_D, LAYOUT_OFFSET_P, LAYOUT_OFFSET_S)       \
        return w;                                                                      \
    }                                                                                  \
    index++;

int64_t modarm_layout(int64_t k, int64_t *out, int64_t cap)
{
    int64_t index = 0, w = 0;
    MODARM_STRUCTS(LAYOUT_CASE)
    return -1;
}

/* struct k's field names in C order, comma-separated (NULL past the last struct) */
#define NAME_I(name) #name ","
#define NAME_D(name) NAME_I(name)
#define NAME_P(type, name) NAME_I(name)
#define NAME_S(type, name) NAME_I(name)
#define NAMES_CASE(type, list)                                                          \
    if (k == index) return list(NAME_I, NAME_D, NAME_P, NAME_S);                       \
    index++;

const char *modarm_fields(int64_t k)
{
    int64_t index = 0;
    MODARM_STRUCTS(NAMES_CASE)
    return 0;
}
