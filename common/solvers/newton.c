/* The Newton step of the interior-point backend, written out for the problem's structure.
 *
 * The same function as the CasADi-generated ``newton`` / ``again`` of iteration.py (same
 * inputs, outputs and layouts; tests/test_newton_c.py compares them), without the generic
 * code's scalar temporaries: every per-step block of the Riccati recursion is a small dense
 * row-major matrix and its products are loops over contiguous rows that the compiler can
 * vectorise. Notation as in riccati.py: n = 2m, one step's Jacobians Φ, Bψ and Hessian
 * blocks Huu, Huz are 2×2 block matrices of diagonal m×m blocks (one 2×2 block per mode);
 * 𝒯 = diag(T, T) carries a step's modal coordinates into the next step's; 𝓜 = diag(M, M)
 * maps the last ones to task coordinates.
 *
 * Compiled once per task dimension m (-DVICMPC_M=m); N is an argument.
 */
#include <math.h>
#include <string.h>

#ifndef VICMPC_M
#error "compile with -DVICMPC_M=<task dimension>"
#endif

enum { M = VICMPC_M, NS = 2 * VICMPC_M, PARAMS = VICMPC_M * VICMPC_M + VICMPC_M + 1 };

/* floor of a Cholesky pivot relative to the largest diagonal entry (riccati._PIVOT_FLOOR) */
static const double PIVOT_FLOOR = 1e-14;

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

/* p̃ = 𝒯ᵀ p. */
static void carry_back(double T[M][M], const double *p, double *pt)
{
    for (int h = 0; h < 2; ++h)
        for (int i = 0; i < M; ++i) {
            double s = 0.0;
            for (int l = 0; l < M; ++l)
                s += T[l][i] * p[h * M + l];
            pt[h * M + i] = s;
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
 * riccati.cholesky: a failed pivot (≤ 0 or NaN) is floored so the factor stays finite; the
 * returned pivot is the first failed one, else the least. */
static double cholesky(double A[NS][NS], double L[NS][NS])
{
    double largest = 0.0;
    for (int j = 0; j < NS; ++j)
        largest = fabs(A[j][j]) > largest ? fabs(A[j][j]) : largest;
    const double floor_ = PIVOT_FLOOR * largest + 1e-300;
    double least = INFINITY, first_failed = 0.0;
    int failed = 0;
    memset(L, 0, sizeof(double) * NS * NS);
    for (int j = 0; j < NS; ++j) {
        double d = A[j][j];
        for (int k = 0; k < j; ++k)
            d -= L[j][k] * L[j][k];
        if (!(d > 0.0) && !failed) {
            failed = 1;
            first_failed = d;
        }
        least = d < least ? d : least;
        const double pivot = sqrt(d > floor_ ? d : floor_);
        L[j][j] = pivot;
        for (int i = j + 1; i < NS; ++i) {
            double s = A[i][j];
            for (int k = 0; k < j; ++k)
                s -= L[i][k] * L[j][k];
            L[i][j] = s / pivot;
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

/* Largest α ≤ 1 with d + α·sign·step ≥ (1 − τ)·d for all entries (iteration.
 * _fraction_to_boundary), given 1/d (``inverse``); sign = 0 takes d = ``inverse`` itself and
 * step as it is. */
static double fraction_to_boundary(int size, const double *inverse, const double *step,
                                   double sign, double tau)
{
    double fastest = 0.0; /* comparisons with NaN are false: NaNs are ignored, as by fmax */
    for (int j = 0; j < size; ++j) {
        const double s = sign == 0.0 ? step[j] : sign * step[j];
        const double rate = s >= 0.0 ? 0.0 : sign == 0.0 ? -s / inverse[j] : -s * inverse[j];
        fastest = rate > fastest ? rate : fastest;
    }
    return fastest <= tau ? 1.0 : tau / fastest;
}

/* The arguments, in order (one pointer each; scalars as pointers to one double):
 *  0 params (N columns of m² + m + 1)   1 M (m × m, column-major)
 *  2 lower   3 upper (nw = nN + n)      4 weight   5 centre (nN)   6 eps (n)
 *  7 w   8 y   9 zl  10 zu             11 Phi  12 B  13 Huu  14 Huz (4m nonzeros a step)
 * 15 c (n)  16 mu  17 delta  18 tau
 * 19 L  20 W (n × nN, column-major; outputs of a factorisation, inputs of a re-solve)
 * 21 pivots (N)  22 dw  23 dy  24 dzl  25 dzu  26 step_info (pivot, slope, α_primal, α_dual)
 * 27 work (4 nN + 2 n doubles)
 * factor = 1: factor and solve (iteration's ``newton``); 0: re-solve with the stored L, W
 * (``again``; pivots untouched, step_info[0] = 0). Returns 0. */
int vicmpc_newton(int N, int factor, double **arg)
{
    const double *params = arg[0], *Mmap = arg[1], *lower = arg[2], *upper = arg[3];
    const double *weight = arg[4], *centre = arg[5], *eps = arg[6];
    const double *w = arg[7], *y = arg[8], *zl = arg[9], *zu = arg[10];
    const double *Phi_nz = arg[11], *B_nz = arg[12], *Huu_nz = arg[13], *Huz_nz = arg[14];
    const double *c = arg[15];
    const double mu = *arg[16], delta = *arg[17], tau = *arg[18];
    double *Lout = arg[19], *Wout = arg[20], *pivots = arg[21];
    double *dw = arg[22], *dy = arg[23], *dzl = arg[24], *dzu = arg[25], *info = arg[26];
    const int nx = N * NS, nw = nx + NS;
    /* work: r (nN), w_k (nN), 1/(w − lower), 1/(upper − w) (nN + n each) */
    double *r = arg[27], *wk = r + nx, *inv_l = wk + nx, *inv_u = inv_l + nw;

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
        for (int i = 0; i < M; ++i) {
            double s = 0.0;
            for (int l = 0; l < M; ++l) {
                s += Mmap[l + i * M] * p_N[h * M + l];
                for (int j = 0; j < M; ++j)
                    P[h * M + i][h * M + j] += Mmap[l + i * M] * P_N[h * M + l] * Mmap[l + j * M];
            }
            p[h * M + i] = s;
        }

    /* backward recursion */
    double least_pivot = INFINITY;
    for (int k = N - 1; k >= 0; --k) {
        double T[M][M], pt[NS], ru[NS];
        modal_block Phi, B;
        load_basis_change(params, k, T);
        load_block(Phi_nz, k, &Phi);
        load_block(B_nz, k, &B);
        double *Lk = Lout + (long)k * NS * NS, *Wk = Wout + (long)k * NS * NS;
        double *wvec = wk + (long)k * NS;
        carry_back(T, p, pt);
        block_transpose_vector(&B, pt, ru);
        for (int i = 0; i < NS; ++i)
            ru[i] += r[k * NS + i];
        if (factor) {
            double Pt[NS][NS], PB[NS][NS], PPhi[NS][NS], Ruu[NS][NS], W[NS][NS], L[NS][NS];
            modal_block Huu, Huz;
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
        double T[M][M], du[NS], moved[NS];
        modal_block Phi, B;
        load_basis_change(params, k, T);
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
        for (int g = 0; g < 2; ++g)
            for (int i = 0; i < M; ++i) {
                double s = 0.0;
                for (int j = 0; j < M; ++j)
                    s += T[i][j] * moved[g * M + j];
                dz[g * M + i] = s;
            }
    }

    /* δz_N = 𝓜 δζ_N; the slacks' step, the multipliers' steps, the step scalars */
    double slope = 0.0;
    for (int j = 0; j < nx; ++j)
        slope += r[j] * dw[j];
    for (int g = 0; g < 2; ++g)
        for (int i = 0; i < M; ++i) {
            double s = 0.0;
            for (int l = 0; l < M; ++l)
                s += Mmap[i + l * M] * dz[g * M + l];
            const int a = g * M + i, j = nx + a;
            const double sigma = zl[j] * inv_l[j] + zu[j] * inv_u[j];
            const double gradient = mu * inv_u[j] - mu * inv_l[j];
            dw[j] = s / eps[a] + c[a];
            dy[a] = sigma * dw[j] + gradient - y[a];
            slope += gradient * dw[j];
        }
    for (int j = 0; j < nw; ++j) {
        dzl[j] = (mu - zl[j] * dw[j]) * inv_l[j] - zl[j];
        dzu[j] = (mu + zu[j] * dw[j]) * inv_u[j] - zu[j];
    }
    const double alpha_primal = fmin(fraction_to_boundary(nw, inv_l, dw, 1.0, tau),
                                     fraction_to_boundary(nw, inv_u, dw, -1.0, tau));
    const double alpha_dual = fmin(fraction_to_boundary(nw, zl, dzl, 0.0, tau),
                                   fraction_to_boundary(nw, zu, dzu, 0.0, tau));
    info[0] = factor ? least_pivot : 0.0;
    info[1] = slope;
    info[2] = alpha_primal;
    info[3] = alpha_dual;
    return 0;
}

/* Accept a step (interior.InteriorPointSolver._line_search): w ← w_trial, y ← y + α·dy, and
 * the bound multipliers z ← z + α_dual·dz kept within a factor κ of μ / distance (Ipopt's
 * κ_Σ). The arguments: 0 w  1 w_trial  2 y  3 dy  4 zl  5 dzl  6 zu  7 dzu  8 lower  9 upper
 * (nw or ny long) and 10 the scalars (α, α_dual, μ, κ). Returns 0. */
int vicmpc_accept(int nw, int ny, double **arg)
{
    double *w = arg[0], *y = arg[2], *zl = arg[4], *zu = arg[6];
    const double *w_trial = arg[1], *dy = arg[3], *dzl = arg[5], *dzu = arg[7];
    const double *lower = arg[8], *upper = arg[9], *scalars = arg[10];
    const double alpha = scalars[0], alpha_dual = scalars[1], mu = scalars[2];
    const double kappa = scalars[3];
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
