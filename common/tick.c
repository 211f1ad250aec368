/* The 1 kHz tick's linear algebra in C: eq. 2 and the task error, the double diagonalisation
 * with continuous slots (eq. 6), eq. 3 with the null-space posture, the torque guards, the
 * momentum observer and the passivity terms, with the rotation maps (log₃, Jlog₃ and its
 * rate) by Pinocchio's own formulas; a sinusoidal x_ref(t) and K_ref(t), the gain bounds'
 * loads, and the state sample filled in place. The same computations as dynamics.py,
 * diagonalisation.py, impedance.py, guards.py, observer.py, passivity.py, references.py,
 * schedules.py and safety.py (the readable statement, and the fallback without a compiler);
 * tests/test_tick.py and tests/test_kernel_inputs.py check they agree.
 *
 * The context struct `vicmpc_tick` and the VICMPC_TICK_* constants are generated from the
 * table in tick_layout.py and prepended to this file. Matrices are row-major.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define NMAX VICMPC_TICK_NMAX
#define MMAX VICMPC_TICK_MMAX

/* ---- small dense helpers (row-major; a is r×c) ---------------------------------------- */

static void matmul(const double *a, const double *b, double *out, int r, int k, int c) {
    for (int i = 0; i < r; i++)
        for (int j = 0; j < c; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++) s += a[i * k + l] * b[l * c + j];
            out[i * c + j] = s;
        }
}

/* out = aᵀ b with a (k×r), b (k×c) */
static void matmul_tn(const double *a, const double *b, double *out, int r, int k, int c) {
    for (int i = 0; i < r; i++)
        for (int j = 0; j < c; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++) s += a[l * r + i] * b[l * c + j];
            out[i * c + j] = s;
        }
}

/* out = a bᵀ with a (r×k), b (c×k) */
static void matmul_nt(const double *a, const double *b, double *out, int r, int k, int c) {
    for (int i = 0; i < r; i++)
        for (int j = 0; j < c; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++) s += a[i * k + l] * b[j * k + l];
            out[i * c + j] = s;
        }
}

static void matvec(const double *a, const double *x, double *out, int r, int c) {
    for (int i = 0; i < r; i++) {
        double s = 0.0;
        for (int j = 0; j < c; j++) s += a[i * c + j] * x[j];
        out[i] = s;
    }
}

/* out = aᵀ x with a (r×c) */
static void matvec_t(const double *a, const double *x, double *out, int r, int c) {
    for (int j = 0; j < c; j++) out[j] = 0.0;
    for (int i = 0; i < r; i++)
        for (int j = 0; j < c; j++) out[j] += a[i * c + j] * x[i];
}

/* Cholesky a = L Lᵀ (L lower, row-major, zeros above); 0 unless positive definite */
static int cholesky(const double *a, double *L, int m) {
    memset(L, 0, sizeof(double) * m * m);
    for (int j = 0; j < m; j++) {
        double d = a[j * m + j];
        for (int k = 0; k < j; k++) d -= L[j * m + k] * L[j * m + k];
        if (!(d > 0.0)) return 0;
        d = sqrt(d);
        L[j * m + j] = d;
        for (int i = j + 1; i < m; i++) {
            double s = a[i * m + j];
            for (int k = 0; k < j; k++) s -= L[i * m + k] * L[j * m + k];
            L[i * m + j] = s / d;
        }
    }
    return 1;
}

/* the inverse of a general a (m×m) by LU with partial pivoting, in the order of LAPACK's
 * unblocked getrf and getrs (as numpy.linalg.inv solves a x = I): for m = 1 exactly 1/a;
 * 0 if a pivot vanishes */
static int lu_inverse(const double *a, double *out, int m) {
    double LU[MMAX * MMAX];
    int piv[MMAX];
    memcpy(LU, a, sizeof(double) * m * m);
    for (int j = 0; j < m; j++) {
        int p = j;
        for (int i = j + 1; i < m; i++) if (fabs(LU[i * m + j]) > fabs(LU[p * m + j])) p = i;
        piv[j] = p;
        if (LU[p * m + j] == 0.0) return 0;
        if (p != j)
            for (int k = 0; k < m; k++) {
                double t = LU[j * m + k]; LU[j * m + k] = LU[p * m + k]; LU[p * m + k] = t;
            }
        double r = 1.0 / LU[j * m + j];
        for (int i = j + 1; i < m; i++) LU[i * m + j] *= r;
        for (int i = j + 1; i < m; i++)
            for (int k = j + 1; k < m; k++) LU[i * m + k] += LU[i * m + j] * -LU[j * m + k];
    }
    for (int i = 0; i < m * m; i++) out[i] = 0.0;
    for (int i = 0; i < m; i++) out[i * m + i] = 1.0;
    for (int j = 0; j < m; j++)  /* the row swaps, then L y = P b, then U x = y per column */
        if (piv[j] != j)
            for (int k = 0; k < m; k++) {
                double t = out[j * m + k]; out[j * m + k] = out[piv[j] * m + k];
                out[piv[j] * m + k] = t;
            }
    for (int c = 0; c < m; c++) {
        for (int k = 0; k < m; k++)
            if (out[k * m + c] != 0.0)
                for (int i = k + 1; i < m; i++) out[i * m + c] -= out[k * m + c] * LU[i * m + k];
        for (int k = m - 1; k >= 0; k--)
            if (out[k * m + c] != 0.0) {
                out[k * m + c] /= LU[k * m + k];
                for (int i = 0; i < k; i++) out[i * m + c] -= out[k * m + c] * LU[i * m + k];
            }
    }
    return 1;
}

/* the inverse of a lower-triangular L */
static void lower_inverse(const double *L, double *out, int m) {
    memset(out, 0, sizeof(double) * m * m);
    for (int j = 0; j < m; j++) {
        out[j * m + j] = 1.0 / L[j * m + j];
        for (int i = j + 1; i < m; i++) {
            double s = 0.0;
            for (int k = j; k < i; k++) s -= L[i * m + k] * out[k * m + j];
            out[i * m + j] = s / L[i * m + i];
        }
    }
}

/* Eigen-decomposition of a symmetric a (m×m) by cyclic Jacobi rotations: values ascending,
 * vectors in the columns of Q (the order numpy.linalg.eigh returns) */
static void symmetric_eigen(const double *a, double *values, double *Q, int m) {
    double A[MMAX * MMAX], V[MMAX * MMAX];
    memcpy(A, a, sizeof(double) * m * m);
    for (int i = 0; i < m * m; i++) V[i] = 0.0;
    for (int i = 0; i < m; i++) V[i * m + i] = 1.0;
    for (int sweep = 0; sweep < 64; sweep++) {
        double off = 0.0, diag = 0.0;
        for (int i = 0; i < m; i++) {
            diag += A[i * m + i] * A[i * m + i];
            for (int j = i + 1; j < m; j++) off += A[i * m + j] * A[i * m + j];
        }
        if (off <= 1e-36 * diag || off == 0.0) break;
        for (int p = 0; p < m; p++)
            for (int q = p + 1; q < m; q++) {
                double apq = A[p * m + q];
                if (apq == 0.0) continue;
                double theta = (A[q * m + q] - A[p * m + p]) / (2.0 * apq);
                double t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < m; k++) {  /* A ← Jᵀ A J */
                    double akp = A[k * m + p], akq = A[k * m + q];
                    A[k * m + p] = c * akp - s * akq;
                    A[k * m + q] = s * akp + c * akq;
                }
                for (int k = 0; k < m; k++) {
                    double apk = A[p * m + k], aqk = A[q * m + k];
                    A[p * m + k] = c * apk - s * aqk;
                    A[q * m + k] = s * apk + c * aqk;
                }
                for (int k = 0; k < m; k++) {
                    double vkp = V[k * m + p], vkq = V[k * m + q];
                    V[k * m + p] = c * vkp - s * vkq;
                    V[k * m + q] = s * vkp + c * vkq;
                }
            }
    }
    int order[MMAX];
    for (int i = 0; i < m; i++) order[i] = i;
    for (int i = 1; i < m; i++)  /* insertion sort by value, stable */
        for (int j = i; j > 0 && A[order[j] * m + order[j]] < A[order[j - 1] * m + order[j - 1]]; j--) {
            int tmp = order[j]; order[j] = order[j - 1]; order[j - 1] = tmp;
        }
    for (int j = 0; j < m; j++) {
        values[j] = A[order[j] * m + order[j]];
        for (int i = 0; i < m; i++) Q[i * m + j] = V[i * m + order[j]];
    }
}

static void skew(const double *w, double *S) {
    S[0] = 0.0;   S[1] = -w[2]; S[2] = w[1];
    S[3] = w[2];  S[4] = 0.0;   S[5] = -w[0];
    S[6] = -w[1]; S[7] = w[0];  S[8] = 0.0;
}

/* ---- log₃, Jlog₃ and exp₃ as Pinocchio computes them ------------------------------------
 * Pinocchio's formulas, branches and Taylor thresholds (its spatial/log.hxx and explog.hxx),
 * in its order of operations: Ȧ below is a central difference, which turns any difference
 * in Jlog₃ into a hundred-thousand-fold larger one, so the formulas must be the same ones.
 * Matrices are row-major 3×3; M[i * 3 + j] is Pinocchio's M(i, j). */

#define EPS 2.220446049250313e-16 /* DBL_EPSILON */
#define PI 3.141592653589793

static double taylor_precision(int degree) { return pow(EPS, 1.0 / (double)(degree + 1)); }

static double norm3(const double *v) { return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

static void cross3(const double *a, const double *b, double *out) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

/* renormalize_rotation_matrix: columns 0 and 1 normalised, 2 = 0 × 1, then 0 = 1 × 2 */
static void renormalize(const double *R, double *out) {
    double c0[3], c1[3], c2[3], n0, n1;
    for (int i = 0; i < 3; i++) { c0[i] = R[i * 3]; c1[i] = R[i * 3 + 1]; }
    n0 = norm3(c0); n1 = norm3(c1);
    for (int i = 0; i < 3; i++) { c0[i] /= n0; c1[i] /= n1; }
    cross3(c0, c1, c2);
    cross3(c1, c2, c0);
    for (int i = 0; i < 3; i++) { out[i * 3] = c0[i]; out[i * 3 + 1] = c1[i]; out[i * 3 + 2] = c2[i]; }
}

/* internal::compute_theta_axis<i0>: angle and axis near θ = π from the largest diagonal term */
static void theta_axis(int i0, double val, const double *R, double *angle, double *axis) {
    const int i1 = (i0 + 1) % 3, i2 = (i0 + 2) % 3;
    const double s = sqrt(val + EPS + EPS * EPS) * (R[i2 * 3 + i1] >= R[i1 * 3 + i2] ? 1.0 : -1.0);
    axis[i0] = s / 2.0;
    axis[i1] = 1.0 / (2.0 * s) * (R[i1 * 3 + i0] + R[i0 * 3 + i1]);
    axis[i2] = 1.0 / (2.0 * s) * (R[i2 * 3 + i0] + R[i0 * 3 + i2]);
    const double w = 1.0 / (2.0 * s) * (R[i2 * 3 + i1] - R[i1 * 3 + i2]);
    const double axis_norm = norm3(axis);
    *angle = 2.0 * atan2(axis_norm, w);
    for (int i = 0; i < 3; i++) axis[i] /= axis_norm;
}

/* log3_impl: the rotation vector of R and its angle θ */
static void log3(const double *R, double *theta, double *out) {
    const double prec = taylor_precision(2);
    double Rn[9];
    renormalize(R, Rn);
    const double tr = Rn[0] + Rn[4] + Rn[8];
    const double cos_value = (tr - 1.0) / 2.0;
    double val[3];
    for (int k = 0; k < 3; k++) val[k] = 2.0 * Rn[k * 4] - tr + 1.0;
    int i0 = val[0] >= val[1] ? (val[0] >= val[2] ? 0 : 2) : (val[1] >= val[2] ? 1 : 2);
    double theta_singular, axis_singular[3];
    theta_axis(i0, val[i0], Rn, &theta_singular, axis_singular);
    const double acos_expansion = sqrt(2.0 * (1.0 - cos_value) + EPS * EPS);
    const double theta_nominal = tr <= 3.0 - prec
        ? (tr >= -1.0 + prec ? acos(cos_value) : PI - acos_expansion) : acos_expansion;
    double antisym[3];
    antisym[0] = 0.5 * (Rn[7] - Rn[5]);
    antisym[1] = 0.5 * (Rn[2] - Rn[6]);
    antisym[2] = 0.5 * (Rn[3] - Rn[1]);
    const double n2 = antisym[0] * antisym[0] + antisym[1] * antisym[1] + antisym[2] * antisym[2];
    const double t = theta_nominal >= prec ? theta_nominal / sin(theta_nominal)
                                           : 1.0 + n2 / 6.0 + n2 * n2 * 3.0 / 40.0;
    const int nominal = cos_value >= -1.0 + prec;
    *theta = nominal ? theta_nominal : theta_singular;
    for (int k = 0; k < 3; k++) out[k] = nominal ? t * antisym[k] : theta_singular * axis_singular[k];
}

/* Jlog3(R): the right Jacobian of log₃ at R */
static void jlog3(const double *R, double *J) {
    double theta, l[3];
    log3(R, &theta, l);
    const double st = sin(theta), ct = cos(theta);
    const double st_1mct = st / (1.0 - ct);
    const double prec = taylor_precision(3);
    const double alpha = theta < prec ? 1.0 / 12.0 + theta * theta / 720.0
                                      : 1.0 / (theta * theta) - st_1mct / (2.0 * theta);
    const double diag = theta < prec ? 0.5 * (2.0 - theta * theta / 6.0) : 0.5 * (theta * st_1mct);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) J[i * 3 + j] = (alpha * l[i]) * l[j];
    for (int i = 0; i < 3; i++) J[i * 4] += diag;
    const double h0 = 0.5 * l[0], h1 = 0.5 * l[1], h2 = 0.5 * l[2];
    J[1] -= h2; J[2] += h1; J[3] += h2; J[5] -= h0; J[6] -= h1; J[7] += h0;
}

/* exp3: the rotation of rotation vector v */
static void exp3(const double *v, double *out) {
    const double prec = taylor_precision(3);
    const double t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + EPS * EPS;
    const double t = sqrt(t2), st = sin(t);
    double ct = cos(t);
    const double a_vxvx = t > prec ? (1 - ct) / t2 : 1.0 / 2.0 - t2 / 24;
    const double a_vx = t > prec ? st / t : 1.0 - t2 / 6;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) out[i * 3 + j] = (a_vxvx * v[i]) * v[j];
    out[1] -= a_vx * v[2]; out[3] += a_vx * v[2];
    out[2] += a_vx * v[1]; out[6] -= a_vx * v[1];
    out[5] -= a_vx * v[0]; out[7] += a_vx * v[0];
    ct = t > prec ? ct : 1.0 - t2 / 2;
    for (int i = 0; i < 3; i++) out[i * 4] += ct;
}

/* dynamics.rotation_maps: E = R_refᵀ R, J_body = Rᵀ J_ω, ω_b = J_body q̇, log₃(E), A = Jlog₃(E)
 * and Ȧ by the central difference of dynamics._orientation_map_rate */
static void rotation_maps(vicmpc_tick *c) {
    const int n = c->n;
    double E[9], theta, step[3], Es[9], S[9], plus[9], minus[9];
    matmul_tn(c->ref_rotation, c->rotation, E, 3, 3, 3);
    matmul_tn(c->rotation, c->J6 + 3 * n, c->J_body, 3, 3, n);
    matvec(c->J_body, c->qd, c->omega_body, 3, n);
    log3(E, &theta, c->rotation_error);
    jlog3(E, c->A);
    const double *w = c->omega_body;
    const double speed = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    if (speed < 1e-12) {
        memset(c->dA, 0, sizeof(double) * 9);
        return;
    }
    const double h = 1e-5 / speed;
    for (int i = 0; i < 3; i++) step[i] = w[i] * h;
    exp3(step, S);
    matmul(E, S, Es, 3, 3, 3);
    jlog3(Es, plus);
    for (int i = 0; i < 3; i++) step[i] = -w[i] * h;
    exp3(step, S);
    matmul(E, S, Es, 3, 3, 3);
    jlog3(Es, minus);
    for (int i = 0; i < 9; i++) c->dA[i] = (plus[i] - minus[i]) / (2.0 * h);
}

/* ---- Pinocchio's terms, from its own data ------------------------------------------------
 * M, M⁻¹, C, g and the frame's pose as Pinocchio's algorithms left them, and the frame's
 * local-world-aligned Jacobian and its time variation from the joint Jacobians by Pinocchio's
 * formulas and order of operations (its frames.hxx: translateJointJacobian, then for J̇ the
 * term of the frame's velocity), what getFrameJacobian and getFrameJacobianTimeVariation
 * return, bit for bit: with p the frame's position, v, ω the parent joint's velocity,
 *     J_v = J_v,joint − p × J_ω,    J̇_v = (J̇_v,joint − p × J̇_ω) − (v + ω × p) × J_ω */
static void load_terms(vicmpc_tick *c) {
    const int n = c->n;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            c->M[i * n + j] = c->pin_Mt[j * n + i];
            c->Cm[i * n + j] = c->pin_Ct[j * n + i];
        }
    memcpy(c->Minv, c->pin_Minv, sizeof(double) * n * n);
    memcpy(c->gravity, c->pin_g, sizeof(double) * n);
    memcpy(c->position, c->pin_position, sizeof(double) * 3);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) c->rotation[i * 3 + j] = c->pin_Rt[j * 3 + i];
    const double *p = c->position, *ov = c->pin_ov;
    double w[3], turn[3], a[3], b[3];
    cross3(ov + 3, p, turn);
    for (int i = 0; i < 3; i++) w[i] = ov[i] + turn[i];         /* v + ω × p */
    for (int j = 0; j < n; j++) {
        const double *Jj = c->pin_Jt + 6 * j, *dJj = c->pin_dJt + 6 * j;
        const int in = c->support[j] > 0.5;
        cross3(p, Jj + 3, a);
        cross3(p, dJj + 3, b);
        cross3(w, Jj + 3, turn);
        for (int r = 0; r < 3; r++) {
            c->J6[r * n + j] = in ? Jj[r] - a[r] : 0.0;
            c->J6[(r + 3) * n + j] = in ? Jj[r + 3] : 0.0;
            c->dJ6[r * n + j] = in ? (dJj[r] - b[r]) - turn[r] : 0.0;
            c->dJ6[(r + 3) * n + j] = in ? dJj[r + 3] : 0.0;
        }
    }
}

/* ---- eq. 2 and the task error --------------------------------------------------------- */

static void task_rows(vicmpc_tick *c, double *dJ) {
    const int n = c->n, nt = c->translations;
    for (int i = 0; i < nt; i++) {
        int row = c->rows[i];
        memcpy(c->J + i * n, c->J6 + row * n, sizeof(double) * n);
        memcpy(dJ + i * n, c->dJ6 + row * n, sizeof(double) * n);
        c->x_err[i] = c->position[row] - c->ref_position[row];
    }
    if (!c->orientation) return;
    rotation_maps(c);                                           /* A, Ȧ, J_body, ω_b, log₃ */
    double dJb[3 * NMAX], W[9], tmp[3 * NMAX];
    matmul_tn(c->rotation, c->dJ6 + 3 * n, dJb, 3, 3, n);
    skew(c->omega_body, W);
    matmul(W, c->J_body, tmp, 3, 3, n);
    for (int i = 0; i < 3 * n; i++) dJb[i] -= tmp[i];          /* Rᵀ J̇_ω − [ω_b]ₓ J_body */
    matmul(c->A, c->J_body, c->J + nt * n, 3, 3, n);
    matmul(c->dA, c->J_body, dJ + nt * n, 3, 3, n);
    matmul(c->A, dJb, tmp, 3, 3, n);
    for (int i = 0; i < 3 * n; i++) dJ[nt * n + i] += tmp[i];
    for (int i = 0; i < 3; i++) c->x_err[nt + i] = c->rotation_error[i];
}

/* eq. 2: Λ, μ, J#; returns VICMPC_TICK_OK or VICMPC_TICK_SINGULAR */
static int task_dynamics(vicmpc_tick *c) {
    const int n = c->n, m = c->m, nt = c->translations;
    double dJ[MMAX * NMAX], JMinv[MMAX * NMAX], inv[MMAX * MMAX], L[MMAX * MMAX],
           B[MMAX * NMAX], LB[MMAX * NMAX];
    task_rows(c, dJ);
    matvec(c->J, c->qd, c->xd_err, m, n);
    for (int i = 0; i < nt; i++) c->xd_err[i] -= c->ref_velocity[c->rows[i]];
    matvec(c->Cm, c->qd, c->coriolis, n, n);
    matvec(dJ, c->qd, c->Jdot_qd, m, n);
    matmul(c->J, c->Minv, JMinv, m, n, n);
    matmul_nt(JMinv, c->J, inv, m, n, m);                      /* Λ⁻¹ = J M⁻¹ Jᵀ */
    if (!cholesky(inv, L, m) || !lu_inverse(inv, c->Lambda, m)) return VICMPC_TICK_SINGULAR;
    double big = 0.0;
    for (int i = 0; i < m; i++)
        for (int j = 0; j < m; j++) {
            double s = 0.5 * (c->Lambda[i * m + j] + c->Lambda[j * m + i]);
            c->Lambda[i * m + j] = c->Lambda[j * m + i] = s;
            big = fmax(big, fabs(s));
        }
    int finite = 1;
    for (int i = 0; i < m; i++) finite &= isfinite(c->x_err[i]);
    if (!finite || !(big <= VICMPC_TICK_SINGULAR_INERTIA)) return VICMPC_TICK_SINGULAR;
    matmul_tn(JMinv, c->Lambda, c->J_pinv_dyn, n, m, m);       /* J# = M⁻¹ Jᵀ Λ */
    matmul(JMinv, c->Cm, B, m, n, n);
    for (int i = 0; i < m * n; i++) B[i] -= dJ[i];             /* J M⁻¹ C − J̇ */
    matmul(c->Lambda, B, LB, m, m, n);                         /* (Λ (J M⁻¹ C − J̇)) J# */
    matmul(LB, c->J_pinv_dyn, c->mu, m, n, m);
    return VICMPC_TICK_OK;
}

/* ---- eq. 6 with slots continuing the previous basis (diagonalisation.ModeTracker) ------ */

static double assignment_score(const double *score, const int *perm, int m) {
    double total = 0.0;
    for (int k = 0; k < m; k++) total += score[k * m + perm[k]];
    return total;
}

static int next_permutation(int *p, int m) {
    int i = m - 2;
    while (i >= 0 && p[i] >= p[i + 1]) i--;
    if (i < 0) return 0;
    int j = m - 1;
    while (p[j] <= p[i]) j--;
    int t = p[i]; p[i] = p[j]; p[j] = t;
    for (int a = i + 1, b = m - 1; a < b; a++, b--) { t = p[a]; p[a] = p[b]; p[b] = t; }
    return 1;
}

/* perm maximising Σ_k score[k, perm[k]]: greedy if every slot's best mode differs, else the
 * first best permutation in lexicographic order */
static void best_assignment(const double *score, int *perm, int m) {
    int used[MMAX] = {0}, unique = 1;
    for (int k = 0; k < m; k++) {
        int best = 0;
        for (int j = 1; j < m; j++) if (score[k * m + j] > score[k * m + best]) best = j;
        perm[k] = best;
        if (used[best]++) unique = 0;
    }
    if (unique) return;
    int p[MMAX];
    for (int k = 0; k < m; k++) p[k] = k;
    double best = -1.0;
    do {
        double total = assignment_score(score, p, m);
        if (total > best) { best = total; memcpy(perm, p, sizeof(int) * m); }
    } while (next_permutation(p, m));
}

static int modes(vicmpc_tick *c) {
    const int m = c->m;
    double L[MMAX * MMAX], Li[MMAX * MMAX], T[MMAX * MMAX], S[MMAX * MMAX], Q[MMAX * MMAX],
           v[MMAX], H[MMAX * MMAX], P[MMAX * MMAX], overlap[MMAX * MMAX], score[MMAX * MMAX];
    int perm[MMAX];
    if (!cholesky(c->Lambda, L, m)) return VICMPC_TICK_SINGULAR;
    lower_inverse(L, Li, m);
    matmul(Li, c->K_ref, T, m, m, m);
    matmul_nt(T, Li, S, m, m, m);                               /* L⁻¹ K L⁻ᵀ */
    for (int i = 0; i < m; i++)
        for (int j = i; j < m; j++) S[i * m + j] = S[j * m + i] = 0.5 * (S[i * m + j] + S[j * m + i]);
    symmetric_eigen(S, v, Q, m);
    if (!(v[0] > 0.0)) return VICMPC_TICK_NOT_SPD;
    matmul(L, Q, H, m, m, m);
    matmul(Li, c->H, P, m, m, m);                               /* L⁻¹ H_prev */
    matmul_tn(P, Q, overlap, m, m, m);                          /* H_prevᵀ Λ⁻¹ H */
    for (int i = 0; i < m * m; i++) score[i] = fabs(overlap[i]);
    best_assignment(score, perm, m);
    for (int k = 0; k < m; k++) {
        double sign = overlap[k * m + perm[k]] < 0.0 ? -1.0 : 1.0;
        for (int i = 0; i < m; i++) c->H[i * m + k] = H[i * m + perm[k]] * sign;
        c->v[k] = v[perm[k]];
    }
    return VICMPC_TICK_OK;
}

/* safety.Reflexes.check: whether the state is past a limit (a joint past its margin moving
 * out faster than the creep, a joint too fast, the flange too fast along the task's axes) */
static int past_reflex(const vicmpc_tick *c) {
    const double creep = c->reflex_creep;
    for (int j = 0; j < c->n; j++) {
        double x = c->q[j], xd = c->qd[j], fastest = c->reflex_qd_max[j];
        if ((x < c->reflex_q_low[j] && xd < -creep) || (x > c->reflex_q_high[j] && xd > creep))
            return 1;
        if (!(-fastest <= xd && xd <= fastest)) return 1;
    }
    double speed2 = 0.0;
    for (int i = 0; i < c->translations; i++) {
        double s = c->xd_err[i] + c->ref_velocity[c->rows[i]];
        speed2 += s * s;
    }
    return speed2 > c->reflex_speed_max * c->reflex_speed_max;
}

/* references.SinusoidalPose.at: p0 + a ⊙ sin(ω t + φ), its rate and curvature (R_ref is
 * constant: set once) */
static void sinusoidal_reference(vicmpc_tick *c) {
    for (int i = 0; i < 3; i++) {
        double arg = c->ref_omega[i] * c->t + c->ref_phase[i];
        double s = sin(arg);
        c->ref_position[i] = c->ref_p0[i] + c->ref_amplitude[i] * s;
        c->ref_velocity[i] = c->ref_rate[i] * cos(arg);
        c->ref_acceleration[i] = c->ref_curvature[i] * s;
    }
}

int vicmpc_tick_dynamics(vicmpc_tick *c) {
    if (!c->pin_Mt) return VICMPC_TICK_UNBOUND;
    if (c->sinusoid) sinusoidal_reference(c);
    load_terms(c);
    int status = task_dynamics(c);
    if (status == VICMPC_TICK_OK && c->reflexes_armed && past_reflex(c))
        return VICMPC_TICK_REFLEX;
    return status;
}

/* schedules.evaluate of a Sinusoid: offset + amplitude ⊙ sin(ω ⊙ t + φ), entry-wise (one sine
 * where every entry has the same ω and φ) */
static void sinusoidal_stiffness(vicmpc_tick *c) {
    const int mm = c->m * c->m;
    const double t = c->kref_t;
    double s = sin(c->kref_omega[0] * t + c->kref_phase[0]);
    for (int i = 0; i < mm; i++) {
        if (!c->kref_uniform) s = sin(c->kref_omega[i] * t + c->kref_phase[i]);
        c->K_ref[i] = c->kref_offset[i] + c->kref_amplitude[i] * s;
    }
}

int vicmpc_tick_modes(vicmpc_tick *c) {
    if (c->kref_sinusoid) sinusoidal_stiffness(c);
    return modes(c);
}

int vicmpc_tick_modes_stack(vicmpc_tick *c) {
    const int m = c->m, mm = m * m;
    for (int i = 0; i < c->steps; i++) {
        memcpy(c->K_ref, c->K_stack + i * mm, sizeof(double) * mm);
        int status = modes(c);
        if (status != VICMPC_TICK_OK) { c->failed_step = i; return status; }
        memcpy(c->H_stack + i * mm, c->H, sizeof(double) * mm);
        memcpy(c->v_stack + i * m, c->v, sizeof(double) * m);
    }
    return VICMPC_TICK_OK;
}

/* ---- eq. 8 and 9: K(v) = H diag(v) Hᵀ, D(ξ, v) = 2 H diag(ξ ⊙ √v) Hᵀ (diagonalisation.py) -- */

/* The largest row sum of |S A S|, S = diag(scale) (safety.GainLimits); NaN where A has one. */
static double scaled_load(const double *A, const double *scale, int m) {
    double most = 0.0;
    for (int i = 0; i < m; i++) {
        double row = 0.0;
        for (int j = 0; j < m; j++) row += fabs(A[i * m + j]) * scale[j];
        row *= scale[i];
        if (isnan(row)) return row;  /* as numpy's max: a bound not shown to hold */
        if (row > most) most = row;
    }
    return most;
}

int vicmpc_tick_modal_gains(vicmpc_tick *c) {
    const int m = c->m;
    double Hv[MMAX * MMAX], Hw[MMAX * MMAX];
    for (int i = 0; i < m; i++)
        for (int k = 0; k < m; k++) {
            Hv[i * m + k] = c->gain_H[i * m + k] * c->gain_v[k];
            Hw[i * m + k] = c->gain_H[i * m + k] * (2.0 * c->gain_xi[k] * sqrt(c->gain_v[k]));
        }
    matmul_nt(Hv, c->gain_H, c->gain_K, m, m, m);
    matmul_nt(Hw, c->gain_H, c->gain_D, m, m, m);
    c->gain_load[0] = scaled_load(c->gain_K, c->gain_k_scale, m);
    c->gain_load[1] = scaled_load(c->gain_D, c->gain_d_scale, m);
    return VICMPC_TICK_OK;
}

/* ---- eq. 3, the guards, the observer --------------------------------------------------- */

static void control_torque(vicmpc_tick *c) {
    const int n = c->n, m = c->m, nt = c->translations;
    double a[MMAX], f[MMAX], w[NMAX], MD[MMAX * MMAX], joint[NMAX], jt[MMAX];
    matvec(c->Minv, c->coriolis, w, n, n);
    matvec(c->J, w, a, m, n);
    for (int i = 0; i < m; i++) a[i] -= c->Jdot_qd[i];
    matvec(c->Lambda, a, f, m, m);                              /* Λ (J M⁻¹ C q̇ − J̇ q̇) */
    for (int i = 0; i < m; i++) a[i] = i < nt ? c->ref_acceleration[c->rows[i]] : 0.0;
    double la[MMAX], dx[MMAX], kx[MMAX];
    matvec(c->Lambda, a, la, m, m);
    for (int i = 0; i < m * m; i++) MD[i] = c->mu[i] + c->D_d[i];
    matvec(MD, c->xd_err, dx, m, m);
    matvec(c->K_d, c->x_err, kx, m, m);
    for (int i = 0; i < m; i++) f[i] = la[i] - dx[i] - kx[i] + f[i];
    matvec_t(c->J, f, c->tau, m, n);
    for (int i = 0; i < n; i++) c->tau[i] += c->gravity[i];
    if (!c->posture) return;
    for (int i = 0; i < n; i++)
        joint[i] = -c->posture_stiffness * (c->q[i] - c->q_nominal[i])
                   - c->posture_damping * c->qd[i];
    matvec_t(c->J_pinv_dyn, joint, jt, n, m);                   /* J#ᵀ τ_joint */
    matvec_t(c->J, jt, w, m, n);
    for (int i = 0; i < n; i++) c->tau[i] += joint[i] - w[i];
}

/* guards.TorqueGuard: returns the VICMPC_TICK_GUARD_* bits of what it changed */
static int guard(vicmpc_tick *c) {
    const int n = c->n;
    int acted = 0, finite = 1;
    for (int i = 0; i < n; i++) finite &= isfinite(c->tau[i]);
    if (!finite) {
        memcpy(c->tau, c->tau_last, sizeof(double) * n);
        return VICMPC_TICK_GUARD_NON_FINITE;
    }
    for (int i = 0; i < n; i++) {
        double out = fmin(fmax(c->tau[i], -c->tau_max[i]), c->tau_max[i]);
        if (out != c->tau[i]) acted |= VICMPC_TICK_GUARD_SATURATED;
        c->tau[i] = out;
    }
    if (isfinite(c->rate_step[0])) {
        double step = c->rate_step[0];
        for (int i = 0; i < n; i++) {
            double out = fmin(fmax(c->tau[i], c->tau_last[i] - step), c->tau_last[i] + step);
            if (out != c->tau[i]) acted |= VICMPC_TICK_GUARD_RATE_LIMITED;
            c->tau[i] = out;
        }
    }
    memcpy(c->tau_last, c->tau, sizeof(double) * n);
    return acted;
}

/* observer.MomentumObserver.update and task_wrench */
static void observe(vicmpc_tick *c) {
    const int n = c->n;
    double p[NMAX], ct[NMAX];
    matvec(c->M, c->qd, p, n, n);
    if (!c->observer_started) {
        memcpy(c->momentum0, p, sizeof(double) * n);
        c->observer_started = 1;
    }
    matvec_t(c->Cm, c->qd, ct, n, n);                           /* Cᵀ q̇ */
    for (int i = 0; i < n; i++) {
        c->residual[i] = c->observer_gain[i] * (p[i] - c->momentum0[i] - c->integral[i]);
        c->integral[i] += (c->tau[i] + ct[i] - c->gravity[i] + c->residual[i]) * c->dt;
    }
    matvec_t(c->J_pinv_dyn, c->residual, c->F_ext_hat, n, c->m);
}

/* ---- passivity.PassivityMonitor.update: the period that ended, then the tick's terms ---- */

static double dot(const double *a, const double *b, int n) {
    double s = 0.0;
    for (int i = 0; i < n; i++) s += a[i] * b[i];
    return s;
}

static double quadratic(const double *A, const double *x, int m) {     /* xᵀ A x */
    double Ax[MMAX];
    matvec(A, x, Ax, m, m);
    return dot(x, Ax, m);
}

static void account_passivity(vicmpc_tick *c) {
    const int m = c->m;
    double *p = c->passivity;
    if (c->passivity_started) {                    /* the forces of the last tick, held */
        double half = 0.5 * c->dt;
        p[VICMPC_TICK_P_DISSIPATED_ENERGY] +=
            half * (p[VICMPC_TICK_P_DISSIPATION_POWER] + dot(c->damping_force, c->xd_err, m));
        p[VICMPC_TICK_P_PORT_ENERGY] +=
            half * (p[VICMPC_TICK_P_PORT_POWER] + dot(c->port_force, c->xd_err, m));
    }
    double spring = quadratic(c->K_d, c->x_err, m);
    double step = c->passivity_started ? 0.5 * (spring - quadratic(c->K_last, c->x_err, m)) : 0.0;
    memcpy(c->K_last, c->K_d, sizeof(double) * m * m);
    p[VICMPC_TICK_P_STEP] = step;
    if (step != 0.0) {
        p[VICMPC_TICK_P_STIFFNESS_ENERGY] += step;
        if (step > 0.0) p[VICMPC_TICK_P_STIFFNESS_ENERGY_INJECTED] += step;
        if (c->switching) p[VICMPC_TICK_P_SWITCH_ENERGY] += step;
    }
    c->switching = 0;
    c->passivity_started = 1;
    p[VICMPC_TICK_P_STIFFNESS_POWER] = step / c->dt;
    p[VICMPC_TICK_P_STORAGE] = 0.5 * (quadratic(c->Lambda, c->xd_err, m) + spring);
    matvec(c->D_d, c->xd_err, c->damping_force, m, m);
    memcpy(c->port_force, c->F_ext_hat, sizeof(double) * m);
    p[VICMPC_TICK_P_DISSIPATION_POWER] = dot(c->xd_err, c->damping_force, m);
    p[VICMPC_TICK_P_PORT_POWER] = dot(c->xd_err, c->F_ext_hat, m);
}

int vicmpc_tick_command(vicmpc_tick *c) {
    control_torque(c);
    return guard(c);
}

/* dynamics.TaskDynamics.wrench_to_task: Jᵀ F = J_vᵀ f + J_ωᵀ τ, so translations keep f and the
 * orientation part is A⁻ᵀ Rᵀ τ (A = Jlog₃(R_refᵀR)) */
/* ---- a state sample filled in place (services/loop/sampler.py lays it out) -------------- */

int vicmpc_tick_pack(vicmpc_tick *c) {
    for (int i = 0; i < c->copies; i++)
        memcpy(c->sample + c->copy_at[i], (const void *)(intptr_t)c->copy_from[i],
               (size_t)c->copy_bytes[i]);
    for (int i = 0; i < c->floats; i++) {  /* msgpack's float 64 is big-endian */
        unsigned char bytes[8], *out = c->sample + c->float_at[i];
        memcpy(bytes, (const void *)(intptr_t)c->float_from[i], 8);
        for (int j = 0; j < 8; j++)
            out[j] = bytes[VICMPC_TICK_LITTLE_ENDIAN ? 7 - j : j];
    }
    return VICMPC_TICK_OK;
}

int vicmpc_tick_task_wrench(vicmpc_tick *c) {
    const int nt = c->translations;
    for (int i = 0; i < nt; i++) c->F_ext[i] = c->wrench[c->rows[i]];
    if (!c->orientation) return VICMPC_TICK_OK;
    double At[9], Ai[9], tau_b[3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) At[i * 3 + j] = c->A[j * 3 + i];
    if (!lu_inverse(At, Ai, 3)) return VICMPC_TICK_SINGULAR;
    matvec_t(c->rotation, c->wrench + 3, tau_b, 3, 3);          /* Rᵀ τ */
    matvec(Ai, tau_b, c->F_ext + nt, 3, 3);
    return VICMPC_TICK_OK;
}

int vicmpc_tick_observe(vicmpc_tick *c) {
    observe(c);
    account_passivity(c);
    return VICMPC_TICK_OK;
}
