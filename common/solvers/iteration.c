/* One interior-point iteration (iteration.py) written out for the problem's structure.
 *
 * The same functions as the CasADi-generated ``evaluate``, ``newton`` / ``again`` and
 * ``trial`` of iteration.py (same inputs, outputs and layouts; tests/test_native.py compares
 * them), and ``accept`` (the step to the next iterate). The Riccati recursion works on small
 * dense row-major blocks whose products are loops over contiguous rows that the compiler
 * vectorises, instead of generic code's scalar temporaries. Notation as in riccati.py:
 * n = 2m, one step's Jacobians Φ, Bψ and Hessian blocks Huu, Huz are 2×2 block matrices of
 * diagonal m×m blocks (one 2×2 block per mode); 𝒯 = diag(T, T) carries a step's modal
 * coordinates into the next step's; 𝓜 = diag(M, M) maps the last ones to task coordinates.
 *
 * native.py prepends #define lines (VICMPC_M = m and the constants below that are defined
 * in Python), the CasADi-generated per-mode functions and the enumerations of boundary.py's
 * table (every function's argument indices and the fields of its small vectors, which the
 * code below uses by name), and compiles it once per task dimension m; N is an argument.
 */
#include <math.h>
#include <string.h>
#include <time.h>

#ifndef VICMPC_M
#error "define VICMPC_M (the task dimension); native.py builds this file"
#endif

enum { M = VICMPC_M, NS = 2 * VICMPC_M, PARAMS = VICMPC_M * VICMPC_M + VICMPC_M + 1 };

/* floor of a Cholesky pivot relative to the largest diagonal entry (unrolled.PIVOT_FLOOR) */
static const double PIVOT_FLOOR = VICMPC_PIVOT_FLOOR;

/* One per-step block with one 2×2 block per mode: b[row half][column half][mode]. */
typedef struct {
    double b[2][2][M];
} modal_block;

/* The block of step k from CasADi's nonzeros (column-major; column c = h·m + i holds the
 * rows i and m + i). */
static void load_block(const double *nonzeros, int k, modal_block *out)
{
    const double *x = nonzeros + (long)k * 4 * M;
    for (int h = 0; h < 2; ++h)
        for (int i = 0; i < M; ++i) {
            out->b[0][h][i] = x[2 * (h * M + i)];
            out->b[1][h][i] = x[2 * (h * M + i) + 1];
        }
}

/* T (row-major) of step k: the parameter column starts with vec T (column-major). */
static void load_basis_change(const double *params, int k, double T[M][M])
{
    const double *p = params + (long)k * PARAMS;
    for (int i = 0; i < M; ++i)
        for (int j = 0; j < M; ++j)
            T[i][j] = p[i + j * M];
}

/* out = Xᵀ A for a modal block X and a dense A (NS × NS): row c = h·m + i of the result is
 * Σ_g X[g][h][i] · row (g·m + i) of A. */
static void block_transpose_times(const modal_block *X, double A[NS][NS], double out[NS][NS])
{
    for (int h = 0; h < 2; ++h)
        for (int i = 0; i < M; ++i) {
            const double a = X->b[0][h][i], b = X->b[1][h][i];
            double *o = out[h * M + i];
            const double *top = A[i], *bottom = A[M + i];
            for (int j = 0; j < NS; ++j)
                o[j] = a * top[j] + b * bottom[j];
        }
}

/* out = A X for a dense A and a modal block X. */
static void times_block(double A[NS][NS], const modal_block *X, double out[NS][NS])
{
    for (int r = 0; r < NS; ++r) {
        const double *a = A[r];
        double *o = out[r];
        for (int h = 0; h < 2; ++h)
            for (int i = 0; i < M; ++i)
                o[h * M + i] = a[i] * X->b[0][h][i] + a[M + i] * X->b[1][h][i];
    }
}

/* out = diag(A, A) v, or diag(Aᵀ, Aᵀ) v with ``transpose``, for A (m × m) given column-major:
 * 𝒯 (the start of a step's parameter column) and 𝓜 applied to positions and rates alike. */
static void apply_pair(const double *A, int transpose, const double *v, double *out)
{
    for (int h = 0; h < 2; ++h)
        for (int i = 0; i < M; ++i) {
            double s = 0.0;
            for (int l = 0; l < M; ++l)
                s += (transpose ? A[l + i * M] : A[i + l * M]) * v[h * M + l];
            out[h * M + i] = s;
        }
}

/* P̃ = 𝒯ᵀ P 𝒯. */
static void transform_cost_to_go(double T[M][M], double P[NS][NS], double Pt[NS][NS])
{
    double Q[NS][NS]; /* P 𝒯 */
    for (int r = 0; r < NS; ++r)
        for (int h = 0; h < 2; ++h) {
            double *q = Q[r] + h * M;
            const double *a = P[r] + h * M;
            for (int j = 0; j < M; ++j)
                q[j] = 0.0;
            for (int l = 0; l < M; ++l)
                for (int j = 0; j < M; ++j)
                    q[j] += a[l] * T[l][j];
        }
    for (int h = 0; h < 2; ++h)
        for (int i = 0; i < M; ++i) {
            double *o = Pt[h * M + i];
            for (int j = 0; j < NS; ++j)
                o[j] = 0.0;
            for (int l = 0; l < M; ++l) {
                const double t = T[l][i];
                const double *q = Q[h * M + l];
                for (int j = 0; j < NS; ++j)
                    o[j] += t * q[j];
            }
        }
}

/* Xᵀ v for a modal block X. */
static void block_transpose_vector(const modal_block *X, const double *v, double *out)
{
    for (int h = 0; h < 2; ++h)
        for (int i = 0; i < M; ++i)
            out[h * M + i] = X->b[0][h][i] * v[i] + X->b[1][h][i] * v[M + i];
}

/* A dense modal block plus A (A += X). */
static void add_block(const modal_block *X, double A[NS][NS])
{
    for (int g = 0; g < 2; ++g)
        for (int h = 0; h < 2; ++h)
            for (int i = 0; i < M; ++i)
                A[g * M + i][h * M + i] += X->b[g][h][i];
}

/* Cholesky factor L (row-major, lower) of the symmetric A (its lower triangle is read), as
 * unrolled.cholesky: a failed pivot (≤ 0 or NaN) is floored so the factor stays finite; the
 * returned pivot is the first failed one, else the least. */
static double cholesky(double A[NS][NS], double L[NS][NS])
{
    double largest = 0.0;
    for (int j = 0; j < NS; ++j)
        largest = fabs(A[j][j]) > largest ? fabs(A[j][j]) : largest;
    const double floor_ = PIVOT_FLOOR * largest + 1e-300;
    double least = INFINITY, first_failed = 0.0;
    int failed = 0;
    /* right-looking: column j scales the updated column, then updates the trailing lower
     * triangle row by row (contiguous, independent multiply-adds) */
    double S[NS][NS];
    memcpy(S, A, sizeof S);
    memset(L, 0, sizeof(double) * NS * NS);
    for (int j = 0; j < NS; ++j) {
        const double d = S[j][j];
        if (!(d > 0.0) && !failed) {
            failed = 1;
            first_failed = d;
        }
        least = d < least ? d : least;
        const double pivot = sqrt(d > floor_ ? d : floor_), inverse = 1.0 / pivot;
        double column[NS];
        L[j][j] = pivot;
        for (int i = j + 1; i < NS; ++i)
            column[i] = L[i][j] = S[i][j] * inverse;
        for (int i = j + 1; i < NS; ++i) {
            const double l = column[i];
            double *row = S[i];
            for (int k = j + 1; k <= i; ++k)
                row[k] -= l * column[k];
        }
    }
    return failed ? first_failed : least;
}

/* Rows of L⁻¹ A in place (forward substitution on the rows of A). */
static void forward_rows(double L[NS][NS], double A[NS][NS])
{
    for (int i = 0; i < NS; ++i) {
        double *a = A[i];
        for (int k = 0; k < i; ++k) {
            const double l = L[i][k];
            const double *b = A[k];
            for (int j = 0; j < NS; ++j)
                a[j] -= l * b[j];
        }
        const double inverse = 1.0 / L[i][i];
        for (int j = 0; j < NS; ++j)
            a[j] *= inverse;
    }
}

/* L⁻¹ v in place for L given column-major (CasADi's layout of the stored factor), column by
 * column: the chain of dependent operations is one multiply-add and one multiply a row. */
static void forward_vector(const double *L, double *v)
{
    double inverse[NS];
    for (int i = 0; i < NS; ++i)
        inverse[i] = 1.0 / L[i + i * NS];
    for (int i = 0; i < NS; ++i) {
        const double x = v[i] * inverse[i];
        const double *column = L + i * NS;
        v[i] = x;
        for (int k = i + 1; k < NS; ++k)
            v[k] -= column[k] * x;
    }
}

/* L⁻ᵀ v in place for L given column-major, row by row of L (as forward_vector). */
static void backward_vector(const double *L, double *v)
{
    double inverse[NS];
    for (int i = 0; i < NS; ++i)
        inverse[i] = 1.0 / L[i + i * NS];
    for (int i = NS - 1; i >= 0; --i) {
        const double x = v[i] * inverse[i];
        v[i] = x;
        for (int k = 0; k < i; ++k)
            v[k] -= L[i + k * NS] * x;
    }
}

/* α = min(1, τ / the fastest relative approach to a boundary) (iteration._fraction_to_boundary;
 * comparisons with NaN are false, so NaNs are ignored, as by fmax). */
static double boundary_step(double fastest, double tau)
{
    return fastest <= tau ? 1.0 : tau / fastest;
}

/* Largest α ≤ 1 with d + α·sign·step ≥ (1 − τ)·d for all entries, given 1/d. */
static double fraction_to_boundary(int size, const double *inverse_distance,
                                   const double *step, double sign, double tau)
{
    double fastest = 0.0;
    for (int j = 0; j < size; ++j) {
        const double s = sign * step[j];
        const double rate = s >= 0.0 ? 0.0 : -s * inverse_distance[j];
        fastest = rate > fastest ? rate : fastest;
    }
    return boundary_step(fastest, tau);
}

/* The same for a multiplier z > 0 and its step: largest α ≤ 1 with z + α·dz ≥ (1 − τ)·z. */
static double fraction_to_zero(int size, const double *z, const double *dz, double tau)
{
    double fastest = 0.0;
    for (int j = 0; j < size; ++j) {
        const double rate = dz[j] >= 0.0 ? 0.0 : -dz[j] / z[j];
        fastest = rate > fastest ? rate : fastest;
    }
    return boundary_step(fastest, tau);
}

/* The Newton step. The arguments: boundary.NEWTON (one pointer each; scalars as pointers to
 * one double); L, W are n × nN column-major, outputs of a factorisation and inputs of a
 * re-solve; step_info[STEP_PIVOT] is the least pivot, or if any failed the first failure of
 * the backward pass. factor = 1: factor and solve (iteration's ``newton``); 0: re-solve with
 * the stored L, W (``again``; pivots untouched, the pivot reported 0). Returns 0. */
int vicmpc_newton(int N, int factor, double **arg)
{
    const double *params = arg[NEWTON_PARAMS], *Mmap = arg[NEWTON_M], *lower = arg[NEWTON_LOWER];
    const double *upper = arg[NEWTON_UPPER];
    const double *weight = arg[NEWTON_WEIGHT], *centre = arg[NEWTON_CENTRE], *eps = arg[NEWTON_EPS];
    const double *w = arg[NEWTON_W], *y = arg[NEWTON_Y], *zl = arg[NEWTON_ZL], *zu = arg[NEWTON_ZU];
    const double *Phi_nz = arg[NEWTON_PHI], *B_nz = arg[NEWTON_B], *Huu_nz = arg[NEWTON_HUU];
    const double *Huz_nz = arg[NEWTON_HUZ];
    const double *c = arg[NEWTON_C];
    const double mu = *arg[NEWTON_MU], delta = *arg[NEWTON_DELTA], tau = *arg[NEWTON_TAU];
    double *Lout = arg[NEWTON_FACTOR_L], *Wout = arg[NEWTON_FACTOR_W], *pivots = arg[NEWTON_PIVOTS];
    double *dw = arg[NEWTON_DW], *dy = arg[NEWTON_DY], *dzl = arg[NEWTON_DZL];
    double *dzu = arg[NEWTON_DZU], *info = arg[NEWTON_STEP_INFO];
    const int nx = N * NS, nw = nx + NS;
    /* work: r (nN), w_k (nN), 1/(w − lower), 1/(upper − w) (nN + n each) */
    double *r = arg[NEWTON_WORK], *wk = r + nx, *inv_l = wk + nx, *inv_u = inv_l + nw;

    /* barrier terms: r (the plan's gradient), the terminal row's P_N, p_N */
    for (int j = 0; j < nw; ++j) {
        inv_l[j] = 1.0 / (w[j] - lower[j]);
        inv_u[j] = 1.0 / (upper[j] - w[j]);
    }
    for (int j = 0; j < nx; ++j)
        r[j] = 2.0 * weight[j] * (w[j] - centre[j]) + mu * inv_u[j] - mu * inv_l[j];
    double P_N[NS], p_N[NS];
    for (int i = 0; i < NS; ++i) {
        const int j = nx + i;
        const double sigma = zl[j] * inv_l[j] + zu[j] * inv_u[j];
        const double r_s = mu * inv_u[j] - mu * inv_l[j] - y[i];
        P_N[i] = sigma / (eps[i] * eps[i]);
        p_N[i] = (y[i] + sigma * c[i] + r_s) / eps[i];
    }

    /* the cost-to-go at the end: P = 𝓜ᵀ diag(P_N) 𝓜, p = 𝓜ᵀ p_N */
    double P[NS][NS], p[NS];
    memset(P, 0, sizeof P);
    for (int h = 0; h < 2; ++h)
        for (int i = 0; i < M; ++i)
            for (int l = 0; l < M; ++l)
                for (int j = 0; j < M; ++j)
                    P[h * M + i][h * M + j] += Mmap[l + i * M] * P_N[h * M + l] * Mmap[l + j * M];
    apply_pair(Mmap, 1, p_N, p);

    /* backward recursion */
    double least_pivot = INFINITY, failed_pivot = 0.0;
    int failed = 0;
    for (int k = N - 1; k >= 0; --k) {
        double pt[NS], ru[NS];
        modal_block Phi, B;
        load_block(Phi_nz, k, &Phi);
        load_block(B_nz, k, &B);
        double *Lk = Lout + (long)k * NS * NS, *Wk = Wout + (long)k * NS * NS;
        double *wvec = wk + (long)k * NS;
        apply_pair(params + (long)k * PARAMS, 1, p, pt); /* p̃ = 𝒯ᵀ p */
        block_transpose_vector(&B, pt, ru);
        for (int i = 0; i < NS; ++i)
            ru[i] += r[k * NS + i];
        if (factor) {
            double Pt[NS][NS], PB[NS][NS], PPhi[NS][NS], Ruu[NS][NS], W[NS][NS], L[NS][NS];
            double T[M][M];
            modal_block Huu, Huz;
            load_basis_change(params, k, T);
            load_block(Huu_nz, k, &Huu);
            load_block(Huz_nz, k, &Huz);
            transform_cost_to_go(T, P, Pt);
            times_block(Pt, &B, PB);
            times_block(Pt, &Phi, PPhi);
            block_transpose_times(&B, PB, Ruu); /* Bψᵀ P̃ Bψ */
            add_block(&Huu, Ruu);
            for (int i = 0; i < NS; ++i) {
                const int j = k * NS + i;
                Ruu[i][i] += 2.0 * weight[j] + zl[j] * inv_l[j] + zu[j] * inv_u[j] + delta;
            }
            block_transpose_times(&B, PPhi, W); /* Ruz = Huz + Bψᵀ P̃ Φ, then L⁻¹ Ruz */
            add_block(&Huz, W);
            const double pivot = cholesky(Ruu, L);
            pivots[k] = pivot;
            least_pivot = pivot < least_pivot ? pivot : least_pivot;
            if (!(pivot > 0.0) && !failed) {
                failed = 1;
                failed_pivot = pivot;
            }
            forward_rows(L, W);
            for (int i = 0; i < NS; ++i)
                for (int j = 0; j < NS; ++j) {
                    Lk[i + j * NS] = L[i][j];
                    Wk[i + j * NS] = W[i][j];
                }
            block_transpose_times(&Phi, PPhi, P); /* Φᵀ P̃ Φ − Wᵀ W */
            for (int l = 0; l < NS; ++l) {
                const double *wl = W[l];
                for (int i = 0; i < NS; ++i) {
                    const double a = wl[i];
                    double *o = P[i];
                    for (int j = 0; j < NS; ++j)
                        o[j] -= a * wl[j];
                }
            }
        }
        forward_vector(Lk, ru);
        memcpy(wvec, ru, sizeof ru);
        block_transpose_vector(&Phi, pt, p); /* Φᵀ p̃ − Wᵀ w */
        for (int l = 0; l < NS; ++l)
            for (int i = 0; i < NS; ++i)
                p[i] -= Wk[l + i * NS] * ru[l];
    }

    /* forward recursion: δu_k = −L⁻ᵀ (W δζ_k + w_k), δζ_{k+1} = 𝒯 (Φ δζ_k + Bψ δu_k) */
    double dz[NS];
    memset(dz, 0, sizeof dz);
    for (int k = 0; k < N; ++k) {
        const double *Lk = Lout + (long)k * NS * NS, *Wk = Wout + (long)k * NS * NS;
        double du[NS], moved[NS];
        modal_block Phi, B;
        load_block(Phi_nz, k, &Phi);
        load_block(B_nz, k, &B);
        for (int i = 0; i < NS; ++i)
            du[i] = wk[k * NS + i];
        for (int j = 0; j < NS; ++j)
            for (int i = 0; i < NS; ++i)
                du[i] += Wk[i + j * NS] * dz[j];
        backward_vector(Lk, du);
        for (int i = 0; i < NS; ++i)
            dw[k * NS + i] = du[i] = -du[i];
        for (int g = 0; g < 2; ++g)
            for (int i = 0; i < M; ++i)
                moved[g * M + i] = Phi.b[g][0][i] * dz[i] + Phi.b[g][1][i] * dz[M + i]
                    + B.b[g][0][i] * du[i] + B.b[g][1][i] * du[M + i];
        apply_pair(params + (long)k * PARAMS, 0, moved, dz);
    }

    /* δz_N = 𝓜 δζ_N; the slacks' step, the multipliers' steps, the step scalars */
    double slope = 0.0, dz_N[NS];
    for (int j = 0; j < nx; ++j)
        slope += r[j] * dw[j];
    apply_pair(Mmap, 0, dz, dz_N);
    for (int g = 0; g < 2; ++g)
        for (int i = 0; i < M; ++i) {
            const int a = g * M + i, j = nx + a;
            const double sigma = zl[j] * inv_l[j] + zu[j] * inv_u[j];
            const double gradient = mu * inv_u[j] - mu * inv_l[j];
            dw[j] = dz_N[a] / eps[a] + c[a];
            dy[a] = sigma * dw[j] + gradient - y[a];
            slope += gradient * dw[j];
        }
    for (int j = 0; j < nw; ++j) {
        dzl[j] = (mu - zl[j] * dw[j]) * inv_l[j] - zl[j];
        dzu[j] = (mu + zu[j] * dw[j]) * inv_u[j] - zu[j];
    }
    const double alpha_primal = fmin(fraction_to_boundary(nw, inv_l, dw, 1.0, tau),
                                     fraction_to_boundary(nw, inv_u, dw, -1.0, tau));
    const double alpha_dual = fmin(fraction_to_zero(nw, zl, dzl, tau),
                                   fraction_to_zero(nw, zu, dzu, tau));
    info[STEP_PIVOT] = !factor ? 0.0 : failed ? failed_pivot : least_pivot;
    info[STEP_SLOPE] = slope;
    info[STEP_ALPHA_PRIMAL] = alpha_primal;
    info[STEP_ALPHA_DUAL] = alpha_dual;
    return 0;
}

/* Accept a step (iteration_kernel.IterationKernel.accept): w ← w_trial, y ← y + α·dy, and
 * the bound multipliers z ← z + α_dual·dz kept within a factor κ of μ / distance (Ipopt's
 * κ_Σ). The arguments: boundary.ACCEPT. Returns 0. */
int vicmpc_accept(int nw, int ny, double **arg)
{
    double *w = arg[ACCEPT_W], *y = arg[ACCEPT_Y], *zl = arg[ACCEPT_ZL], *zu = arg[ACCEPT_ZU];
    const double *w_trial = arg[ACCEPT_W_TRIAL], *dy = arg[ACCEPT_DY], *dzl = arg[ACCEPT_DZL];
    const double *dzu = arg[ACCEPT_DZU];
    const double *lower = arg[ACCEPT_LOWER], *upper = arg[ACCEPT_UPPER];
    const double *scalars = arg[ACCEPT_SCALARS];
    const double alpha = scalars[SCALAR_ALPHA], alpha_dual = scalars[SCALAR_ALPHA_DUAL];
    const double mu = scalars[SCALAR_MU], kappa = scalars[SCALAR_KAPPA];
    for (int i = 0; i < ny; ++i)
        y[i] += alpha * dy[i];
    for (int j = 0; j < nw; ++j) {
        w[j] = w_trial[j];
        const double central_l = mu / (w[j] - lower[j]), central_u = mu / (upper[j] - w[j]);
        double z = zl[j] + alpha_dual * dzl[j];
        z = z < central_l / kappa ? central_l / kappa : z; /* NaN stays NaN, as np.maximum */
        zl[j] = z > kappa * central_l ? kappa * central_l : z;
        z = zu[j] + alpha_dual * dzu[j];
        z = z < central_u / kappa ? central_u / kappa : z;
        zu[j] = z > kappa * central_u ? kappa * central_u : z;
    }
    return 0;
}

/* ---- derivatives, KKT scalars and trial points: iteration.py's ``evaluate`` and ``trial``
 * The modes' exact steps and their derivatives are CasADi-generated functions prepended to
 * this file (stages.mode_derivative_functions: vicmpc_mode_derivatives_<regime>,
 * vicmpc_mode_step_<regime>); VICMPC_MODE_WORK is their largest work array and
 * VICMPC_SERIES_LIMIT the regime switch of oscillator.regime_index_ca. */

/* one mode's outputs (stages.MODE_DERIVATIVES) and where each part starts */
enum {
    DERIVATIVES = VICMPC_MODE_OUTPUTS, AT_PHI = VICMPC_AT_PHI, AT_B = VICMPC_AT_B,
    AT_HESS_POS = VICMPC_AT_HESS_POS, AT_HESS_RATE = VICMPC_AT_HESS_RATE,
    AT_CROSS_POS = VICMPC_AT_CROSS_POS, AT_CROSS_RATE = VICMPC_AT_CROSS_RATE
};

/* oscillator.regime_index_ca: 0 oscillatory, 1 overdamped, 2 series */
static int regime(double v, double xi, double dt)
{
    const double a = xi * sqrt(v), d = a * a - v;
    return fabs(d * dt * dt) < VICMPC_SERIES_LIMIT ? 2 : d < 0 ? 0 : 1;
}

/* One mode's step of plan entry (x_v, x_ξ) with scale (s_v, s_ξ) from (η, η̇): its value
 * (``out`` 2) or, with ``derivatives``, all 26 outputs of stages.mode_derivative_functions. */
static void mode_step(int derivatives, double eta, double eta_rate, double xv, double xxi,
                      double f, double dt, double sv, double sxi, double *out)
{
    const casadi_real *args[8] = {&eta, &eta_rate, &xv, &xxi, &f, &dt, &sv, &sxi};
    casadi_real *results[1] = {out};
    casadi_real work[VICMPC_MODE_WORK];
    switch (regime(xv * sv, xxi * sxi, dt) + 3 * derivatives) {
    case 0: vicmpc_mode_step_oscillatory(args, results, 0, work, 0); break;
    case 1: vicmpc_mode_step_overdamped(args, results, 0, work, 0); break;
    case 2: vicmpc_mode_step_series(args, results, 0, work, 0); break;
    case 3: vicmpc_mode_derivatives_oscillatory(args, results, 0, work, 0); break;
    case 4: vicmpc_mode_derivatives_overdamped(args, results, 0, work, 0); break;
    default: vicmpc_mode_derivatives_series(args, results, 0, work, 0); break;
    }
}

/* z_N (task coordinates) of the scaled plan x by the exact modal rollout; with ``blocks``
 * (N · m · 26) every step's mode derivatives are kept, and Φ, Bψ written as CasADi's
 * nonzeros (Phi_nz, B_nz). */
static void rollout(int N, const double *zeta0, const double *params, const double *scale,
                    const double *Mmap, const double *x, double *blocks, double *Phi_nz,
                    double *B_nz, double *z_N)
{
    double zeta[NS];
    memcpy(zeta, zeta0, sizeof zeta);
    for (int k = 0; k < N; ++k) {
        const double *p = params + (long)k * PARAMS, *xk = x + k * NS, *sk = scale + k * NS;
        const double dt = p[M * M + M];
        double psi[NS];
        for (int i = 0; i < M; ++i) {
            double out[DERIVATIVES];
            mode_step(blocks != 0, zeta[i], zeta[M + i], xk[i], xk[M + i], p[M * M + i], dt,
                      sk[i], sk[M + i], out);
            psi[i] = out[0];
            psi[M + i] = out[1];
            if (blocks) {
                memcpy(blocks + ((long)k * M + i) * DERIVATIVES, out, sizeof out);
                for (int h = 0; h < 2; ++h)
                    for (int g = 0; g < 2; ++g) {
                        const long at = (long)k * 4 * M + 2 * (h * M + i) + g;
                        Phi_nz[at] = out[AT_PHI + g + 2 * h];
                        B_nz[at] = out[AT_B + g + 2 * h];
                    }
            }
        }
        apply_pair(p, 0, psi, zeta); /* ζ_{k+1} = 𝒯 ψ */
    }
    apply_pair(Mmap, 0, zeta, z_N);
}

/* iteration.py's ``evaluate``. The arguments: boundary.EVALUATE (Phi … Huz, c and kkt are
 * outputs). Returns 0. */
int vicmpc_evaluate(int N, int unused, double **arg)
{
    (void)unused;
    const double *zeta0 = arg[EVALUATE_ZETA0], *params = arg[EVALUATE_PARAMS];
    const double *scale = arg[EVALUATE_SCALE], *Mmap = arg[EVALUATE_M];
    const double *lower = arg[EVALUATE_LOWER], *upper = arg[EVALUATE_UPPER];
    const double *weight = arg[EVALUATE_WEIGHT], *centre = arg[EVALUATE_CENTRE];
    const double *target = arg[EVALUATE_TARGET], *eps = arg[EVALUATE_EPS];
    const double *w = arg[EVALUATE_W], *y = arg[EVALUATE_Y], *zl = arg[EVALUATE_ZL];
    const double *zu = arg[EVALUATE_ZU];
    double *Phi_nz = arg[EVALUATE_PHI], *B_nz = arg[EVALUATE_B], *Huu_nz = arg[EVALUATE_HUU];
    double *Huz_nz = arg[EVALUATE_HUZ];
    double *c = arg[EVALUATE_C], *kkt = arg[EVALUATE_KKT], *blocks = arg[EVALUATE_WORK];
    double *G = blocks + (long)N * M * DERIVATIVES;
    const int nx = N * NS, nw = nx + NS;

    double z_N[NS];
    rollout(N, zeta0, params, scale, Mmap, w, blocks, Phi_nz, B_nz, z_N);
    double feasibility = 0.0, theta = 0.0;
    for (int i = 0; i < NS; ++i) {
        c[i] = (z_N[i] - target[i]) / eps[i] - w[nx + i];
        const double a = fabs(c[i]);
        feasibility = a > feasibility ? a : feasibility;
        theta += a;
    }

    /* costates backwards: λ_N = 𝓜ᵀ y/ε; per step λ̃ = 𝒯ᵀ λ_{k+1} weighs the mode's second
     * derivatives, and λ_k = Φ_kᵀ λ̃ */
    double lam[NS], scaled[NS];
    for (int i = 0; i < NS; ++i)
        scaled[i] = y[i] / eps[i];
    apply_pair(Mmap, 1, scaled, lam);
    for (int k = N - 1; k >= 0; --k) {
        double lt[NS];
        apply_pair(params + (long)k * PARAMS, 1, lam, lt);
        for (int i = 0; i < M; ++i) {
            const double *d = blocks + ((long)k * M + i) * DERIVATIVES;
            const double lp = lt[i], lr = lt[M + i];
            for (int h = 0; h < 2; ++h) {
                for (int g = 0; g < 2; ++g) {
                    const long at = (long)k * 4 * M + 2 * (h * M + i) + g;
                    const int e = g + 2 * h;
                    Huu_nz[at] = lp * d[AT_HESS_POS + e] + lr * d[AT_HESS_RATE + e];
                    Huz_nz[at] = lp * d[AT_CROSS_POS + e] + lr * d[AT_CROSS_RATE + e];
                }
                G[k * NS + h * M + i] = d[AT_B + 2 * h] * lp + d[AT_B + 1 + 2 * h] * lr; /* Bψᵀ λ̃ */
                lam[h * M + i] = d[AT_PHI + 2 * h] * lp + d[AT_PHI + 1 + 2 * h] * lr; /* Φᵀ λ̃ */
            }
        }
    }

    /* the KKT scalars of iteration.py */
    double stationarity = 0.0, product_min = INFINITY, product_max = -INFINITY;
    double multipliers = 0.0, objective = 0.0;
    for (int j = 0; j < nw; ++j) {
        double residual = zu[j] - zl[j];
        if (j < nx) {
            const double e = w[j] - centre[j];
            residual += 2.0 * weight[j] * e + G[j];
            objective += weight[j] * e * e;
        } else {
            residual -= y[j - nx];
        }
        const double a = fabs(residual);
        stationarity = a > stationarity ? a : stationarity;
        const double pl = zl[j] * (w[j] - lower[j]), pu = zu[j] * (upper[j] - w[j]);
        product_min = pl < product_min ? pl : product_min;
        product_min = pu < product_min ? pu : product_min;
        product_max = pl > product_max ? pl : product_max;
        product_max = pu > product_max ? pu : product_max;
        multipliers += zl[j] + zu[j];
    }
    for (int i = 0; i < NS; ++i)
        multipliers += fabs(y[i]);
    kkt[KKT_STATIONARITY] = stationarity;
    kkt[KKT_FEASIBILITY] = feasibility;
    kkt[KKT_THETA] = theta;
    kkt[KKT_PRODUCT_MIN] = product_min;
    kkt[KKT_PRODUCT_MAX] = product_max;
    kkt[KKT_MULTIPLIER_SUM] = multipliers;
    kkt[KKT_OBJECTIVE] = objective;
    return 0;
}

/* iteration.py's ``trial``. The arguments: boundary.TRIAL (values and c_trial are outputs;
 * φ_μ and the barrier are inf outside the bounds). Returns 0. */
int vicmpc_trial(int N, int unused, double **arg)
{
    (void)unused;
    const double *zeta0 = arg[TRIAL_ZETA0], *params = arg[TRIAL_PARAMS], *scale = arg[TRIAL_SCALE];
    const double *Mmap = arg[TRIAL_M];
    const double *lower = arg[TRIAL_LOWER], *upper = arg[TRIAL_UPPER], *weight = arg[TRIAL_WEIGHT];
    const double *centre = arg[TRIAL_CENTRE];
    const double *target = arg[TRIAL_TARGET], *eps = arg[TRIAL_EPS], *w = arg[TRIAL_W_TRIAL];
    const double mu = *arg[TRIAL_MU];
    double *values = arg[TRIAL_VALUES], *c = arg[TRIAL_C_TRIAL];
    const int nx = N * NS, nw = nx + NS;

    double objective = 0.0, logs = 0.0;
    int inside = 1;
    for (int j = 0; j < nx; ++j) {
        const double e = w[j] - centre[j];
        objective += weight[j] * e * e;
    }
    for (int j = 0; j < nw; ++j) {
        const double product = (w[j] - lower[j]) * (upper[j] - w[j]);
        inside &= product > 0.0;
        logs += log(product > 1e-300 ? product : 1e-300);
    }
    double z_N[NS], theta = 0.0;
    rollout(N, zeta0, params, scale, Mmap, w, 0, 0, 0, z_N);
    for (int i = 0; i < NS; ++i) {
        c[i] = (z_N[i] - target[i]) / eps[i] - w[nx + i];
        theta += fabs(c[i]);
    }
    values[VALUE_PHI] = inside ? objective - mu * logs : INFINITY;
    values[VALUE_THETA] = theta;
    values[VALUE_OBJECTIVE] = objective;
    values[VALUE_BARRIER] = inside ? -logs : INFINITY;
    return 0;
}

/* ---- the interior point's control flow: interior_loop.iterate ----------------------------
 * The same iteration as the Python one (μ update, inertia correction, filter line search with
 * second-order corrections), calling the functions above on the argument arrays the Python
 * side prepared for them, so one call runs a whole solve from the iterate in w, y, zl, zu.
 * interior_loop.py keeps the Python version (without a compiler, and as the readable
 * statement of the method); tests/test_native.py compares the two. */

/* Python rounds every operation on its own: no fused multiply-adds here, so the C loop takes
 * the same decisions as the Python one (a last-bit difference can change the path through a
 * non-convex transient). */
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")

typedef struct {
    double **evaluate, **newton, **again, **trial, **accept;
    int N;
} solve_calls;

static double now_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double max2(double a, double b) { return a > b ? a : b; }
static double min2(double a, double b) { return a < b ? a : b; }

/* interior_loop._KktError at μ from the evaluated scalars */
static double kkt_error(const double *kkt, double scale, double mu)
{
    const double complementarity = max2(kkt[KKT_PRODUCT_MAX] - mu, mu - kkt[KKT_PRODUCT_MIN]);
    return max2(max2(kkt[KKT_STATIONARITY] / scale, kkt[KKT_FEASIBILITY]), complementarity / scale);
}

/* (φ_μ, θ) of w_trial */
static void trial_at(const solve_calls *f, double mu, double *phi, double *theta)
{
    *f->trial[TRIAL_MU] = mu;
    vicmpc_trial(f->N, 0, f->trial);
    *phi = f->trial[TRIAL_VALUES][VALUE_PHI];
    *theta = f->trial[TRIAL_VALUES][VALUE_THETA];
}

/* interior_loop._factor: the δ used */
static double factor_with_correction(const solve_calls *f, double mu, double delta_last)
{
    const double tau = max2(0.99, 1.0 - mu);
    double delta = delta_last > 1e-8 ? delta_last / 3.0 : 0.0;
    for (;;) {
        *f->newton[NEWTON_MU] = mu;
        *f->newton[NEWTON_DELTA] = delta;
        *f->newton[NEWTON_TAU] = tau;
        vicmpc_newton(f->N, 1, f->newton);
        const double pivot = f->newton[NEWTON_STEP_INFO][STEP_PIVOT];
        if (pivot > 0.0 || delta > 1e20)
            return delta;
        const double lacking = isfinite(pivot) ? 1.25 * -pivot : 7.0 * delta;
        delta = max2(max2(2.0 * delta, delta + lacking), 1e-8);
    }
}

typedef struct {
    double *pairs; /* (θ, φ) pairs */
    int count;
} filter;

static int dominated(const filter *F, double theta, double phi)
{
    for (int i = 0; i < F->count; ++i)
        if (theta >= F->pairs[2 * i] && phi >= F->pairs[2 * i + 1])
            return 1;
    return 0;
}

typedef struct {
    double theta, theta_max, theta_min, phi, slope, mu;
    const filter *F;
} search;

/* the filter's test of w_trial (Wächter & Biegler 2006, §2.3): accepted, and its f-type */
static int acceptable(const solve_calls *f, const search *s, double alpha, int *f_type)
{
    double phi_t, theta_t;
    trial_at(f, s->mu, &phi_t, &theta_t);
    *f_type = 0;
    if (!isfinite(phi_t) || theta_t > s->theta_max || dominated(s->F, theta_t, phi_t))
        return 0;
    if (s->slope < 0.0 && alpha * pow(min2(-s->slope, 1e100), 2.3) > pow(s->theta, 1.1)
        && s->theta <= s->theta_min) {
        *f_type = 1;
        return phi_t <= s->phi + 1e-8 * alpha * s->slope;
    }
    return theta_t <= (1.0 - 1e-5) * s->theta || phi_t <= s->phi - 1e-8 * s->theta;
}

static void trial_point(int nw, double *w_trial, const double *w, const double *direction,
                        double alpha)
{
    for (int j = 0; j < nw; ++j)
        w_trial[j] = direction[j] * alpha + w[j];
}

/* A whole solve. The arguments: boundary.SOLVE, the argument arrays of vicmpc_evaluate,
 * vicmpc_newton (factor), its re-solve (again), vicmpc_trial and vicmpc_accept, the settings
 * and results (boundary.SETTINGS) and room for the filter (2 · (max_iter + 1) doubles).
 * Returns the status (boundary.STATUS). */
int vicmpc_solve(int N, int max_iter, double **arg)
{
    const solve_calls f = {(double **)arg[SOLVE_EVALUATE], (double **)arg[SOLVE_NEWTON],
                           (double **)arg[SOLVE_AGAIN], (double **)arg[SOLVE_TRIAL],
                           (double **)arg[SOLVE_ACCEPT], N};
    double *settings = arg[SOLVE_SETTINGS];
    const double tol = settings[SETTING_TOL], wall = settings[SETTING_WALL];
    const int max_corrections = (int)settings[SETTING_CORRECTIONS];
    double mu = settings[SETTING_MU];
    const int nw = N * NS + NS;
    const double *kkt = f.evaluate[EVALUATE_KKT], *c = f.evaluate[EVALUATE_C];
    const double *w = f.evaluate[EVALUATE_W];
    double *w_trial = f.trial[TRIAL_W_TRIAL], *c_trial = f.trial[TRIAL_C_TRIAL];
    double *values = f.trial[TRIAL_VALUES];
    const double scale_count = 100.0 * (2.0 * nw + NS);
    filter F = {arg[SOLVE_FILTER], 0};
    const double start = now_s();
    double theta_max = 0.0, theta_min = 0.0, delta = 0.0, objective = 0.0, barrier = INFINITY;
    int bounds_set = 0, known = 0, status = STATUS_MAX_ITER, iterations = 0;
    for (iterations = 1; iterations <= max_iter; ++iterations) {
        if (now_s() - start > wall) {
            status = STATUS_WALL_TIME;
            break;
        }
        vicmpc_evaluate(N, 0, f.evaluate);
        const double scale = max2(1.0, kkt[KKT_MULTIPLIER_SUM] / scale_count);
        const double theta = kkt[KKT_THETA];
        if (kkt_error(kkt, scale, 0.0) <= tol) {
            status = STATUS_CONVERGED;
            break;
        }
        while (mu > tol / 10.0 && kkt_error(kkt, scale, mu) <= 10.0 * mu) {
            mu = max2(tol / 10.0, min2(0.2 * mu, pow(mu, 1.5)));
            F.count = 0;
        }
        delta = factor_with_correction(&f, mu, delta);
        if (!bounds_set) {
            theta_max = 1e4 * max2(1.0, theta);
            theta_min = 1e-4 * max2(1.0, theta);
            bounds_set = 1;
        }
        /* the line search of interior_loop._line_search */
        const double tau = max2(0.99, 1.0 - mu);
        const double *info = f.newton[NEWTON_STEP_INFO], *dw = f.newton[NEWTON_DW];
        const double slope = info[STEP_SLOPE], alpha_max = info[STEP_ALPHA_PRIMAL];
        const double alpha_dual = info[STEP_ALPHA_DUAL];
        double phi_here;
        if (known && isfinite(barrier)) {
            phi_here = objective + mu * barrier;
        } else {
            double ignored;
            memcpy(w_trial, w, sizeof(double) * nw);
            trial_at(&f, mu, &phi_here, &ignored);
        }
        const search s = {theta, theta_max, theta_min, phi_here, slope, mu, &F};
        double alpha = alpha_max;
        int f_type;
        trial_point(nw, w_trial, w, dw, alpha);
        int accepted = acceptable(&f, &s, alpha, &f_type);
        if (!accepted) { /* second-order corrections: same factors, corrected residual */
            double *c_soc = f.again[NEWTON_C];
            for (int i = 0; i < NS; ++i)
                c_soc[i] = alpha_max * c[i];
            for (int k = 0; k < max_corrections; ++k) {
                for (int i = 0; i < NS; ++i)
                    c_soc[i] += c_trial[i];
                *f.again[NEWTON_MU] = mu;
                *f.again[NEWTON_TAU] = tau;
                vicmpc_newton(N, 0, f.again);
                const double alpha_soc = f.again[NEWTON_STEP_INFO][STEP_ALPHA_PRIMAL];
                trial_point(nw, w_trial, w, f.again[NEWTON_DW], alpha_soc);
                accepted = acceptable(&f, &s, alpha_max, &f_type);
                if (accepted || alpha_soc < 0.5 * alpha_max)
                    break;
            }
        }
        while (!accepted && alpha > 1e-10) {
            alpha *= 0.5;
            trial_point(nw, w_trial, w, dw, alpha);
            accepted = acceptable(&f, &s, alpha, &f_type);
        }
        if (!f_type) {
            F.pairs[2 * F.count] = (1.0 - 1e-5) * theta;
            F.pairs[2 * F.count + 1] = phi_here - 1e-8 * theta;
            ++F.count;
        }
        known = accepted;
        objective = values[VALUE_OBJECTIVE];
        barrier = values[VALUE_BARRIER];
        double *scalars = f.accept[ACCEPT_SCALARS];
        scalars[SCALAR_ALPHA] = alpha;
        scalars[SCALAR_ALPHA_DUAL] = alpha_dual;
        scalars[SCALAR_MU] = mu;
        vicmpc_accept(nw, NS, f.accept);
    }
    if (iterations > max_iter)
        iterations = max_iter;
    settings[SETTING_MU] = mu;
    settings[SETTING_STATUS] = status;
    settings[SETTING_ITERATIONS] = iterations;
    return status;
}

#pragma GCC pop_options
