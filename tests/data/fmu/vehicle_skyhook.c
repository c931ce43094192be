/* Skyhook on the whole half car, one FMU for both corners: force_<c> = -c_sky dz_s_<c> (N) at each corner's body
 * point; pitch_rate_seen passes the chassis pitch rate through (rad/s), a signal of the run. */

static int law_reset(Model *m) { return 0; }

static int law_step(Model *m, double t, double h) {
    V(force_front) = -V(c_sky) * V(v_front);
    V(force_rear) = -V(c_sky) * V(v_rear);
    V(pitch_rate_seen) = V(pitch_rate);
    return 0;
}
