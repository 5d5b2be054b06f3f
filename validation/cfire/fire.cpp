// A small compiled FIRE / FIRE 2.0 for the quasistatic network energy: a benchmark
// reference for quasistatic.solvers.fire (validation/bench_fire.py), not a package
// dependency.  Written from the published algorithms:
//   E. Bitzek, P. Koskinen, F. Gaehler, M. Moseler, P. Gumbsch, PRL 97, 170201 (2006)
//   J. Guenole, W. G. Noehring, A. Vaid, F. Houlle, Z. Xie, A. Prakash, E. Bitzek,
//   Comput. Mater. Sci. 175, 109584 (2020)
// with the same parameters, the same branch order and the same stop rule as the
// package's fire(), so that both follow the same trajectory (to rounding).
//
// Energy (units mu*l0; positions flat, interleaved x0, y0, x1, y1, ...):
//   stretching  mu/2 (l - l0)^2 / l0 per bond, d = x_j - x_i + shift_b
//   bending     kb/2 (phi - phi0)^2 per triplet (i, j, k), kb = kappa / lbar,
//               e1 = x_j - x_i + s1, e2 = x_k - x_j + s2,
//               phi = atan2(e1 x e2, e1 . e2), (phi - phi0) wrapped to [-pi, pi)
// The periodic (Lees-Edwards) image shifts are precomputed by the caller.
//
// Build: g++ -O3 -march=native -shared -fPIC fire.cpp -o libcfire.so
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

struct Net {
    int64_t n_dof;
    int64_t M;
    const int64_t* bonds;   // (M, 2)
    const double* shift;    // (M, 2)
    const double* l0;       // (M,)
    double mu;
    int64_t T;
    const int64_t* trip;    // (T, 3)
    const double* tshift;   // (T, 2, 2)
    const double* phi0;     // (T,)
    const double* kb;       // (T,)
};

const double PI = 3.14159265358979323846;

inline double wrap(double a) {
    // Python's (a + pi) % (2 pi) - pi (floor modulo)
    const double p2 = 2.0 * PI;
    double r = std::fmod(a + PI, p2);
    if (r < 0.0) r += p2;
    return r - PI;
}

// Energy, and the gradient dE/dx into g (n_dof) if want_g; gb is scratch (n_dof).
// Built with -DCFIRE_NUMPY_ORDER (and -ffp-contract=off) the arithmetic follows
// quasistatic/energy.py's numpy path operation by operation (g = (k ext) (d / l),
// J = (-ey, ex) / |e|^2, stretching and bending accumulated separately in term order, then
// added), so that the gradient is the numpy one to the last bit.  The default build
// accumulates both into g directly (one pass less; the timed reference).
double energy_gradient(const Net& n, const double* x, double* g, double* gb, bool want_g) {
#ifdef CFIRE_NUMPY_ORDER
    double* gbend = gb;
    if (want_g) std::memset(gb, 0, sizeof(double) * n.n_dof);
#else
    double* gbend = g;
    (void)gb;
#endif
    if (want_g) std::memset(g, 0, sizeof(double) * n.n_dof);
    double Es = 0.0, Eb = 0.0;
    for (int64_t b = 0; b < n.M; ++b) {
        const int64_t i = n.bonds[2 * b], j = n.bonds[2 * b + 1];
        const double dx = (x[2 * j] - x[2 * i]) + n.shift[2 * b];
        const double dy = (x[2 * j + 1] - x[2 * i + 1]) + n.shift[2 * b + 1];
        const double l = std::sqrt(dx * dx + dy * dy);
        const double k = n.mu / n.l0[b];
        const double ext = l - n.l0[b];
        Es += 0.5 * k * ext * ext;
        if (want_g) {
            const double c = k * ext;
            const double gx = c * (dx / l), gy = c * (dy / l);
            g[2 * i] += -gx; g[2 * i + 1] += -gy;
            g[2 * j] += gx; g[2 * j + 1] += gy;
        }
    }
    for (int64_t t = 0; t < n.T; ++t) {
        const int64_t i = n.trip[3 * t], j = n.trip[3 * t + 1], k = n.trip[3 * t + 2];
        const double* s = n.tshift + 4 * t;
        const double ax = (x[2 * j] - x[2 * i]) + s[0], ay = (x[2 * j + 1] - x[2 * i + 1]) + s[1];
        const double bx = (x[2 * k] - x[2 * j]) + s[2], by = (x[2 * k + 1] - x[2 * j + 1]) + s[3];
        const double cr = ax * by - ay * bx, dt = ax * bx + ay * by;
        const double dphi = wrap(std::atan2(cr, dt) - n.phi0[t]);
        Eb += 0.5 * n.kb[t] * dphi * dphi;
        if (want_g) {
            const double w = n.kb[t] * dphi;
            const double ra = ax * ax + ay * ay, rb = bx * bx + by * by;
            // dE/de1 = -w (-ay, ax)/|e1|^2 ; dE/de2 = w (-by, bx)/|e2|^2
            const double g1x = w * (-(-ay / ra)), g1y = w * (-(ax / ra));
            const double g2x = w * (-by / rb), g2y = w * (bx / rb);
            gbend[2 * i] += -g1x; gbend[2 * i + 1] += -g1y;
            gbend[2 * j] += g1x + -g2x; gbend[2 * j + 1] += g1y + -g2y;
            gbend[2 * k] += g2x; gbend[2 * k + 1] += g2y;
        }
    }
#ifdef CFIRE_NUMPY_ORDER
    if (want_g && n.T > 0)
        for (int64_t a = 0; a < n.n_dof; ++a) g[a] += gb[a];
#endif
    return Es + Eb;
}

inline void zero_frozen(const std::vector<int64_t>& frozen, double* g) {
    for (int64_t a : frozen) g[a] = 0.0;
}

// max |component| (fnorm = 0) or max per-node Euclidean norm (fnorm = 1); NaN propagates
double fmax_of(const double* g, int64_t n, int fnorm) {
    double m = 0.0;
    bool bad = false;
    if (fnorm == 0) {
        for (int64_t a = 0; a < n; ++a) {
            const double v = std::fabs(g[a]);
            if (!(v <= m)) { if (v > m) m = v; else bad = true; }
        }
    } else {
        for (int64_t a = 0; a < n; a += 2) {
            const double v = g[a] * g[a] + g[a + 1] * g[a + 1];
            if (!(v <= m)) { if (v > m) m = v; else bad = true; }
        }
        m = std::sqrt(m);
    }
    return bad ? NAN : m;
}

// dot products with 8 independent partial sums (vectorisable without -ffast-math, and not
// bound by the latency of one chain of additions)
inline double dot(const double* a, const double* b, int64_t n) {
    double s[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    int64_t i = 0;
    for (; i + 8 <= n; i += 8)
        for (int r = 0; r < 8; ++r) s[r] += a[i + r] * b[i + r];
    for (; i < n; ++i) s[0] += a[i] * b[i];
    return ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]));
}

// a.b and a.a in one pass
inline void dot2(const double* a, const double* b, int64_t n, double& ab, double& aa) {
    double s[4] = {0, 0, 0, 0}, q[4] = {0, 0, 0, 0};
    int64_t i = 0;
    for (; i + 4 <= n; i += 4)
        for (int r = 0; r < 4; ++r) {
            s[r] += a[i + r] * b[i + r];
            q[r] += a[i + r] * a[i + r];
        }
    for (; i < n; ++i) { s[0] += a[i] * b[i]; q[0] += a[i] * a[i]; }
    ab = (s[0] + s[1]) + (s[2] + s[3]);
    aa = (q[0] + q[1]) + (q[2] + q[3]);
}

}  // namespace

extern "C" {

// Energy and gradient at x (g may be null; scratch: n_dof doubles, used with g).
double cf_energy_gradient(int64_t n_dof, int64_t M, const int64_t* bonds, const double* shift,
                          const double* l0, double mu, int64_t T, const int64_t* trip,
                          const double* tshift, const double* phi0, const double* kb,
                          const double* x, double* g, double* scratch) {
    Net n{n_dof, M, bonds, shift, l0, mu, T, trip, tshift, phi0, kb};
    return energy_gradient(n, x, g, scratch, g != nullptr);
}

// A context holding the network's arrays (not copied: the caller keeps them alive) and a
// scratch buffer, so that repeated gradient calls pass three pointers only.
struct Ctx {
    Net n;
    std::vector<double> scratch;
};

void* cf_context(int64_t n_dof, int64_t M, const int64_t* bonds, const double* shift,
                 const double* l0, double mu, int64_t T, const int64_t* trip,
                 const double* tshift, const double* phi0, const double* kb) {
    return new Ctx{Net{n_dof, M, bonds, shift, l0, mu, T, trip, tshift, phi0, kb},
                   std::vector<double>(n_dof)};
}

void cf_context_free(void* ctx) { delete static_cast<Ctx*>(ctx); }

double cf_gradient(void* ctx, const double* x, double* g) {
    Ctx* c = static_cast<Ctx*>(ctx);
    return energy_gradient(c->n, x, g, c->scratch.data(), true);
}

// FIRE (variant 0) or FIRE 2.0 (variant 1) from x (overwritten with the result).
//   dpar: dt, dtmax, dtmin, maxstep, f_inc, f_dec, alpha0, f_alpha, ftol
//   ipar: maxiter, n_delay, n_uphill_max, initial_delay, variant, fnorm
//   out:  energy, fmax, dt, alpha (on return)
// Returns the number of steps taken; *status: 0 converged, 1 maxiter, 2 stalled,
// 3 non-finite gradient (x is then the last position with a finite gradient).
// The loop is written for speed: fused passes, positions and gradients double-buffered
// (no copies), the fmax pass skipped while |g|^2/n already proves fmax >= ftol, the step
// cap's node norms skipped while the whole step |dt v| is below maxstep.
int64_t cf_fire(int64_t n_dof, const uint8_t* freem, int64_t M, const int64_t* bonds,
                const double* shift, const double* l0, double mu, int64_t T,
                const int64_t* trip, const double* tshift, const double* phi0,
                const double* kb, double* x_io, const double* dpar, const int64_t* ipar,
                double* out, int64_t* status) {
    Net n{n_dof, M, bonds, shift, l0, mu, T, trip, tshift, phi0, kb};
    double dt = dpar[0];
    const double dtmax = dpar[1], dtmin = dpar[2], maxstep = dpar[3], f_inc = dpar[4],
                 f_dec = dpar[5], alpha0 = dpar[6], f_alpha = dpar[7], ftol = dpar[8];
    const int64_t maxiter = ipar[0], n_delay = ipar[1], n_uphill_max = ipar[2];
    const bool initial_delay = ipar[3] != 0, fire2 = ipar[4] != 0;
    const int fnorm = static_cast<int>(ipar[5]);
    const int64_t N = n_dof;

    std::vector<int64_t> frozen;
    int64_t n_count = 0;
    for (int64_t a = 0; a < N; ++a) {
        if (!freem[a]) frozen.push_back(a);
        else if (fnorm == 0 || a % 2 == 0 || !freem[a - 1]) ++n_count;
    }
    const double thr = n_count ? n_count * ftol * ftol * (1.0 + 1e-9) : INFINITY;

    std::vector<double> v(N, 0.0), gbuf0(N), gbuf1(N), scratch(N), xbuf(x_io, x_io + N),
        xbuf2(N);
    double *x = xbuf.data(), *xn = xbuf2.data(), *g = gbuf0.data(), *gn = gbuf1.data();
    double* V = v.data();
    energy_gradient(n, x, g, scratch.data(), true);
    zero_frozen(frozen, g);
    double alpha = alpha0;
    int64_t n_pos = 0, n_neg = 0, it = 0;
    *status = 1;
    for (it = 1; it <= maxiter; ++it) {
        double gv, gg;
        dot2(g, V, N, gv, gg);
        if (!(thr <= gg && gg < INFINITY)) {
            const double fm = fmax_of(g, N, fnorm);
            if (!std::isfinite(fm)) {
                *status = 3;
                if (it > 1) std::swap(x, xn), std::swap(g, gn);
                break;
            }
            if (fm < ftol) { *status = 0; --it; break; }
        }
        const double P = -gv;  // F . v with F = -g
        const double* xfrom = x;
        double vn;
        if (fire2) {
            if (P > 0.0) {
                ++n_pos; n_neg = 0;
                if (n_pos > n_delay) { dt = std::fmin(dt * f_inc, dtmax); alpha *= f_alpha; }
            } else {
                n_pos = 0; ++n_neg;
                if (n_neg > n_uphill_max) { *status = 2; break; }
                if (!(initial_delay && it < n_delay)) {
                    if (dt * f_dec >= dtmin) dt *= f_dec;
                    alpha = alpha0;
                }
                const double h = 0.5 * dt;
                for (int64_t a = 0; a < N; ++a) { xn[a] = x[a] - h * V[a]; V[a] = 0.0; }
                xfrom = xn;
            }
            // v += dt F, |v|^2 in the same pass
            double q[4] = {0, 0, 0, 0};
            int64_t a = 0;
            for (; a + 4 <= N; a += 4)
                for (int r = 0; r < 4; ++r) {
                    const double w = V[a + r] - dt * g[a + r];
                    V[a + r] = w;
                    q[r] += w * w;
                }
            for (; a < N; ++a) { V[a] -= dt * g[a]; q[0] += V[a] * V[a]; }
            vn = std::sqrt((q[0] + q[1]) + (q[2] + q[3]));
            const double fn = std::sqrt(gg);
            if (fn > 0.0) {
                const double c1 = 1.0 - alpha, c2 = alpha * (vn / fn);
                if (dt * vn * (1.0 + 1e-12) < maxstep) {  // no node can exceed maxstep
                    for (int64_t b = 0; b < N; ++b) {
                        V[b] = c1 * V[b] - c2 * g[b];
                        xn[b] = xfrom[b] + dt * V[b];
                    }
                    goto stepped;
                }
                for (int64_t b = 0; b < N; ++b) V[b] = c1 * V[b] - c2 * g[b];
            }
        } else {
            if (P > 0.0) {
                const double vn0 = std::sqrt(dot(V, V, N)), fn = std::sqrt(gg);
                const double c1 = 1.0 - alpha, c2 = alpha * (vn0 / fn);
                // dt and alpha change after the mixing, before v += dt F (Bitzek et al.)
                if (n_pos > n_delay) { dt = std::fmin(dt * f_inc, dtmax); alpha *= f_alpha; }
                ++n_pos;
                double q[4] = {0, 0, 0, 0};
                int64_t a = 0;
                for (; a + 4 <= N; a += 4)
                    for (int r = 0; r < 4; ++r) {
                        const double w = (c1 * V[a + r] - c2 * g[a + r]) - dt * g[a + r];
                        V[a + r] = w;
                        q[r] += w * w;
                    }
                for (; a < N; ++a) {
                    V[a] = (c1 * V[a] - c2 * g[a]) - dt * g[a];
                    q[0] += V[a] * V[a];
                }
                vn = std::sqrt((q[0] + q[1]) + (q[2] + q[3]));
            } else {
                dt *= f_dec;
                alpha = alpha0;
                n_pos = 0;
                double q = 0.0;
                for (int64_t a = 0; a < N; ++a) { V[a] = -(dt * g[a]); q += V[a] * V[a]; }
                vn = std::sqrt(q);
            }
        }
        // the step dt v, scaled so that no node moves more than maxstep
        if (dt * vn * (1.0 + 1e-12) < maxstep) {
            for (int64_t a = 0; a < N; ++a) xn[a] = xfrom[a] + dt * V[a];
        } else {
            double m2 = 0.0;
            for (int64_t a = 0; a < N; a += 2) {
                const double sx = dt * V[a], sy = dt * V[a + 1];
                const double s2 = sx * sx + sy * sy;
                if (s2 > m2) m2 = s2;
            }
            const double m = std::sqrt(m2);
            if (m > maxstep) {
                const double sc = maxstep / m;
                for (int64_t a = 0; a < N; ++a) xn[a] = xfrom[a] + (dt * V[a]) * sc;
            } else {
                for (int64_t a = 0; a < N; ++a) xn[a] = xfrom[a] + dt * V[a];
            }
        }
    stepped:
        energy_gradient(n, xn, gn, scratch.data(), true);
        zero_frozen(frozen, gn);
        std::swap(x, xn);
        std::swap(g, gn);
    }
    if (it > maxiter) it = maxiter;
    std::memcpy(x_io, x, sizeof(double) * N);
    out[0] = energy_gradient(n, x, nullptr, nullptr, false);
    out[1] = fmax_of(g, N, fnorm);
    out[2] = dt;
    out[3] = alpha;
    return it;
}

}  // extern "C"
