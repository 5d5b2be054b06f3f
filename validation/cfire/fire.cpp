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

// Energy, and the gradient dE/dx into g (n_dof) if want_g; gb is scratch (n_dof) for the
// bending part.  The arithmetic follows quasistatic/energy.py operation by operation
// (l = sqrt(dx dx + dy dy), g = (k ext) (d / l), J = (-ey, ex) / |e|^2, stretching and
// bending accumulated node by node in term order, then added), so that built with
// -ffp-contract=off the gradient is the numpy one to the last bit.
double energy_gradient(const Net& n, const double* x, double* g, double* gb, bool want_g) {
    if (want_g) {
        std::memset(g, 0, sizeof(double) * n.n_dof);
        std::memset(gb, 0, sizeof(double) * n.n_dof);
    }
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
            gb[2 * i] += -g1x; gb[2 * i + 1] += -g1y;
            gb[2 * j] += g1x + -g2x; gb[2 * j + 1] += g1y + -g2y;
            gb[2 * k] += g2x; gb[2 * k + 1] += g2y;
        }
    }
    if (want_g && n.T > 0)
        for (int64_t a = 0; a < n.n_dof; ++a) g[a] += gb[a];
    return Es + Eb;
}

inline void zero_frozen(const uint8_t* freem, double* g, int64_t n) {
    for (int64_t a = 0; a < n; ++a)
        if (!freem[a]) g[a] = 0.0;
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

inline double dot(const double* a, const double* b, int64_t n) {
    double s = 0.0;
    for (int64_t i = 0; i < n; ++i) s += a[i] * b[i];
    return s;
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
int64_t cf_fire(int64_t n_dof, const uint8_t* freem, int64_t M, const int64_t* bonds,
                const double* shift, const double* l0, double mu, int64_t T,
                const int64_t* trip, const double* tshift, const double* phi0,
                const double* kb, double* x, const double* dpar, const int64_t* ipar,
                double* out, int64_t* status) {
    Net n{n_dof, M, bonds, shift, l0, mu, T, trip, tshift, phi0, kb};
    double dt = dpar[0];
    const double dtmax = dpar[1], dtmin = dpar[2], maxstep = dpar[3], f_inc = dpar[4],
                 f_dec = dpar[5], alpha0 = dpar[6], f_alpha = dpar[7], ftol = dpar[8];
    const int64_t maxiter = ipar[0], n_delay = ipar[1], n_uphill_max = ipar[2];
    const bool initial_delay = ipar[3] != 0, fire2 = ipar[4] != 0;
    const int fnorm = static_cast<int>(ipar[5]);

    std::vector<double> v(n_dof, 0.0), g(n_dof), gb(n_dof), dx(n_dof), x_ok(x, x + n_dof);
    energy_gradient(n, x, g.data(), gb.data(), true);
    zero_frozen(freem, g.data(), n_dof);
    double alpha = alpha0;
    int64_t n_pos = 0, n_neg = 0, it = 0;
    *status = 1;
    double fm = 0.0;
    for (it = 1; it <= maxiter; ++it) {
        fm = fmax_of(g.data(), n_dof, fnorm);
        if (!std::isfinite(fm)) {
            *status = 3;
            std::memcpy(x, x_ok.data(), sizeof(double) * n_dof);
            energy_gradient(n, x, g.data(), gb.data(), true);
            zero_frozen(freem, g.data(), n_dof);
            break;
        }
        std::memcpy(x_ok.data(), x, sizeof(double) * n_dof);
        if (fm < ftol) { *status = 0; --it; break; }
        // P = F . v with F = -g
        const double P = -dot(g.data(), v.data(), n_dof);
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
                for (int64_t a = 0; a < n_dof; ++a) { x[a] -= h * v[a]; v[a] = 0.0; }
            }
            for (int64_t a = 0; a < n_dof; ++a) v[a] -= dt * g[a];
            const double vn = std::sqrt(dot(v.data(), v.data(), n_dof));
            const double fn = std::sqrt(dot(g.data(), g.data(), n_dof));
            if (fn > 0.0) {
                const double c1 = 1.0 - alpha, c2 = alpha * (vn / fn);
                for (int64_t a = 0; a < n_dof; ++a) v[a] = c1 * v[a] - c2 * g[a];
            }
        } else {
            if (P > 0.0) {
                const double vn = std::sqrt(dot(v.data(), v.data(), n_dof));
                const double fn = std::sqrt(dot(g.data(), g.data(), n_dof));
                const double c1 = 1.0 - alpha, c2 = alpha * (vn / fn);
                for (int64_t a = 0; a < n_dof; ++a) v[a] = c1 * v[a] - c2 * g[a];
                if (n_pos > n_delay) { dt = std::fmin(dt * f_inc, dtmax); alpha *= f_alpha; }
                ++n_pos;
            } else {
                std::fill(v.begin(), v.end(), 0.0);
                dt *= f_dec;
                alpha = alpha0;
                n_pos = 0;
            }
            for (int64_t a = 0; a < n_dof; ++a) v[a] -= dt * g[a];
        }
        // step dt v, scaled so that no node moves more than maxstep
        double m2 = 0.0;
        for (int64_t a = 0; a < n_dof; a += 2) {
            dx[a] = dt * v[a]; dx[a + 1] = dt * v[a + 1];
            const double s = dx[a] * dx[a] + dx[a + 1] * dx[a + 1];
            if (s > m2) m2 = s;
        }
        const double m = std::sqrt(m2);
        const double sc = (m > maxstep) ? maxstep / m : 1.0;
        for (int64_t a = 0; a < n_dof; ++a) x[a] += (sc == 1.0) ? dx[a] : dx[a] * sc;
        energy_gradient(n, x, g.data(), gb.data(), true);
        zero_frozen(freem, g.data(), n_dof);
    }
    if (it > maxiter) it = maxiter;
    out[0] = energy_gradient(n, x, nullptr, nullptr, false);
    out[1] = fmax_of(g.data(), n_dof, fnorm);
    out[2] = dt;
    out[3] = alpha;
    return it;
}

}  // extern "C"
