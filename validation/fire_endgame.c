/* FIRE 2.0 (Guenole et al. 2020, semi-implicit Euler) for purely repulsive harmonic disks with a
 * fixed candidate list; scratch kernel of validation/fire_endgame.py (not part of agf_net).
 * S holds each pair's periodic image shift, fixed while no disk moved more than sqrt(lim2)
 * from ref; the call returns 2 when one did (the caller rebuilds the list), 0 when
 * max|F| <= ftol, 1 after maxsteps.
 * state: [dt, alpha, npos, nneg, steps]; par: [dtmax, dtmin, finc, fdec, alpha0, falpha, ndelay];
 * out: [E, max|F|, steps of this call, contacts]. */
#include <math.h>
#include <stdint.h>

static double forces(int64_t n, const double *x, double *F, const int64_t *I, const int64_t *J,
                     const double *dij, int64_t m, const double *S, double *Eout, int64_t *ncont) {
    double E = 0.0; int64_t nc = 0;
    for (int64_t k = 0; k < 2 * n; k++) F[k] = 0.0;
    for (int64_t k = 0; k < m; k++) {
        int64_t i = I[k], j = J[k];
        double dx = x[2*j] - x[2*i] + S[2*k];
        double dy = x[2*j+1] - x[2*i+1] + S[2*k+1];
        double r2 = dx*dx + dy*dy, d = dij[k];
        if (r2 < d*d) {
            double r = sqrt(r2), xi = 1.0 - r / d, c = xi / (d * r);
            E += 0.5 * xi * xi; nc++;
            F[2*j] += c*dx; F[2*j+1] += c*dy; F[2*i] -= c*dx; F[2*i+1] -= c*dy;
        }
    }
    double fm = 0.0;
    for (int64_t k = 0; k < n; k++) { double f2 = F[2*k]*F[2*k] + F[2*k+1]*F[2*k+1]; if (f2 > fm) fm = f2; }
    *Eout = E; *ncont = nc;
    return sqrt(fm);
}

int64_t fire_run(int64_t n, double *x, double *v, double *F, const int64_t *I, const int64_t *J,
                 const double *dij, int64_t m, const double *S, const double *ref, double lim2,
                 double *state, const double *par, double ftol, int64_t maxsteps, double *out) {
    double dt = state[0], alpha = state[1]; int64_t npos = (int64_t)state[2], nneg = (int64_t)state[3];
    double dtmax = par[0], dtmin = par[1], finc = par[2], fdec = par[3], alpha0 = par[4], falpha = par[5];
    int64_t ndelay = (int64_t)par[6];
    double E; int64_t nc;
    double fm = forces(n, x, F, I, J, dij, m, S, &E, &nc);
    int64_t s = 0, status = 1;
    for (;;) {
        if (fm <= ftol) { status = 0; break; }
        if (s >= maxsteps) { status = 1; break; }
        double P = 0.0;
        for (int64_t k = 0; k < 2*n; k++) P += F[k] * v[k];
        if (P > 0) {
            npos++; nneg = 0;
            if (npos > ndelay) { dt = fmin(dt * finc, dtmax); alpha *= falpha; }
        } else {
            npos = 0; nneg++;
            dt = fmax(dt * fdec, dtmin); alpha = alpha0;
            for (int64_t k = 0; k < 2*n; k++) { x[k] -= 0.5 * dt * v[k]; v[k] = 0.0; }
        }
        double vv = 0.0, ff = 0.0;
        for (int64_t k = 0; k < 2*n; k++) { v[k] += dt * F[k]; vv += v[k]*v[k]; ff += F[k]*F[k]; }
        double mix = ff > 0 ? alpha * sqrt(vv / ff) : 0.0;
        int moved = 0;
        for (int64_t k = 0; k < n; k++) {
            v[2*k] = (1 - alpha) * v[2*k] + mix * F[2*k];
            v[2*k+1] = (1 - alpha) * v[2*k+1] + mix * F[2*k+1];
            x[2*k] += dt * v[2*k]; x[2*k+1] += dt * v[2*k+1];
            double ex = x[2*k] - ref[2*k], ey = x[2*k+1] - ref[2*k+1];
            if (ex*ex + ey*ey > lim2) moved = 1;
        }
        s++;
        fm = forces(n, x, F, I, J, dij, m, S, &E, &nc);
        if (moved) { status = 2; break; }
    }
    state[0] = dt; state[1] = alpha; state[2] = (double)npos; state[3] = (double)nneg; state[4] += (double)s;
    out[0] = E; out[1] = fm; out[2] = (double)s; out[3] = (double)nc;
    return status;
}
