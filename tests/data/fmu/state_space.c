/* A discrete state-space law, one control period from t_k to t_k + h:
 *
 *     force(k) = C xc(k) + D y(k),    xc(k+1) = A xc(k) + B y(k)
 *
 * y = (y1, y2, y3, y4), xc of N_STATES states (m->s), A (N_STATES x N_STATES), B (N_STATES x 4), C (1 x N_STATES), D (1 x 4) the parameters
 * A_i_j, B_i_j, C_j, D_j in row-major order (contiguous value references). N_STATES is given by the build (N_STATES, build_fmu's states). */

static int law_reset(Model *m) { return 0; }

static int law_step(Model *m, double t, double h) {
    const double *y = &V(y1);
    double u = 0.0;
    for (int j = 0; j < 4; j++) u += (&V(D_1))[j] * y[j];
#if N_STATES > 0
    double next[N_STATES];
    for (int i = 0; i < N_STATES; i++) u += (&V(C_1))[i] * m->s[i];
    for (int i = 0; i < N_STATES; i++) {
        double acc = 0.0;
        for (int j = 0; j < N_STATES; j++) acc += (&V(A_1_1))[i * N_STATES + j] * m->s[j];
        for (int j = 0; j < 4; j++) acc += (&V(B_1_1))[i * 4 + j] * y[j];
        next[i] = acc;
    }
    for (int i = 0; i < N_STATES; i++) m->s[i] = next[i];
#endif
    V(force) = u;
    return 0;
}
