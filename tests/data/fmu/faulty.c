/* A law that fails as its parameter mode says, from t = 0.05 s on: 1 segfaults, 2 returns an error from doStep,
 * 3 gives a NaN force; 4 (as a start value) fails the instantiation. Else force = -1000 dz_s. */

static int law_reset(Model *m) { return V(mode) == 4.0; }

static int law_step(Model *m, double t, double h) {
    if (t >= 0.05 && V(mode) == 1.0) {
        volatile double *nowhere = NULL;
        V(force) = *nowhere;
    }
    if (t >= 0.05 && V(mode) == 2.0) return 1;
    V(force) = (t >= 0.05 && V(mode) == 3.0) ? NAN : -1000.0 * V(dz_s);
    return 0;
}
