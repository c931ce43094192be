/* Skyhook: force = -c_sky dz_s (N), a damper from the body to the sky; u > 0 pushes the chassis up.
 *
 * The law of an FMU built by tsfnn.controllers.fmu_build (build.py beside this file): law_reset runs when the FMU
 * is instantiated and at every reset, after the start values are set; law_step is one control period from t to
 * t + h (s). V(name) is the variable of that name (a double): dz_s is an input (m/s), c_sky a parameter (N s/m),
 * force and body_speed outputs (N, m/s). Return 0, or anything else for an error. */

static int law_reset(Model *m) { return 0; }

static int law_step(Model *m, double t, double h) {
    V(force) = -V(c_sky) * V(dz_s);
    V(body_speed) = V(dz_s);  /* a second output: the run's signal body_speed, in signals.parquet */
    return 0;
}
