/* Skyhook: force = -c_sky dz_s (N), the law of tsfnn.controllers.skyhook. */

static int law_reset(Model *m) { return 0; }

static int law_step(Model *m, double t, double h) {
    V(force) = -V(c_sky) * V(dz_s);
    V(body_speed) = V(dz_s);
    return 0;
}
